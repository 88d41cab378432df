"""The report's options, shared by ``campaign report`` and ``python -m analysis.report`` so
that the two commands cannot drift apart (keyword arguments of analysis.report.write_report)."""

from __future__ import annotations

import argparse
from pathlib import Path

def _number(text: str, kind=float):
    try:
        return kind(text)
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"must be {'an integer' if kind is int else 'a number'}, got {text!r}") from None

def _fraction(text: str) -> float:
    value = _number(text)
    if not 0.0 < value < 1.0:
        raise argparse.ArgumentTypeError(f"must be between 0 and 1 (exclusive), got {text}")
    return value

def _positive_float(text: str) -> float:
    value = _number(text)
    if not value > 0.0:
        raise argparse.ArgumentTypeError(f"must be positive, got {text}")
    return value

def _count(minimum: int):
    def parse(text: str) -> int:
        value = _number(text, int)
        if value < minimum:
            raise argparse.ArgumentTypeError(f"must be an integer >= {minimum}, got {text}")
        return value
    return parse

def add_report_options(parser: argparse.ArgumentParser) -> None:
    """The options of :func:`write_report`, shared by ``campaign report`` and
    ``python -m analysis.report`` so that the two commands cannot drift apart."""
    parser.add_argument("--confidence", type=_fraction, default=0.95,
                        help="level of every interval; tests are at 1 - confidence "
                             "(default 0.95)")
    parser.add_argument("--target", type=_positive_float, default=None,
                        help="target relative standard error for the realization plan "
                             "(default: an adaptive campaign's own, else 0.05)")
    parser.add_argument("--resamples", type=_count(1), default=499,
                        help="bootstrap resamples for the survival goodness of fit "
                             "(default 499)")
    parser.add_argument("--seed", type=_count(0), default=0,
                        help="seed of the goodness-of-fit bootstrap (default 0)")
    parser.add_argument("--field-maps", type=_count(0), default=4,
                        help="grid points whose fields are drawn at most, in pairs side by "
                             "side; every point's averaged fields go to fields.nc regardless "
                             "(default 4)")
    parser.add_argument("--no-snapshots", action="store_true",
                        help="leave out the pictures of the packing just after opening (they "
                             "settle a packing again when it is not in the packing cache)")
    parser.add_argument("--packing-cache", metavar="DIR",
                        help="where the campaign cached its settled packings (default: "
                             "HOPPERFLOW_CACHE or <output>/packings, as for the run)")

def report_options(args: argparse.Namespace) -> dict:
    """Keyword arguments of :func:`write_report` from options added by
    :func:`add_report_options`."""
    return {"confidence": args.confidence, "target": args.target,
            "n_resamples": args.resamples, "seed": args.seed,
            "max_field_maps": args.field_maps, "snapshots": not args.no_snapshots,
            "packing_cache": campaign_packing_cache(args.packing_cache, args.output)}

def campaign_packing_cache(option, output) -> Path:
    """The packing cache the campaign in ``output`` used: the run's own rule (--packing-cache,
    else HOPPERFLOW_CACHE, else <output>/packings), so the report's pictures find its packings."""
    from campaign.store import packing_cache_dir

    return packing_cache_dir(option, Path(output))
