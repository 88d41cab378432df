"""``python -m campaign``: the same as the ``campaign`` command."""

import sys

from campaign.cli import main

sys.exit(main())
