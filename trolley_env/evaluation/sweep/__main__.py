"""``python -m trolley_env.evaluation.sweep --config FILE [--address ADDR] [--out DIR] [--resume [--retry-failed]]``."""

import sys

from trolley_env.evaluation.sweep.cli import main

sys.exit(main())
