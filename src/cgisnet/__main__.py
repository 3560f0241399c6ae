"""`python -m cgisnet COMMAND …` = `cgisnet COMMAND …` (e.g. under `torchrun -m cgisnet …`)."""

import sys

from cgisnet.cli import main

sys.exit(main())
