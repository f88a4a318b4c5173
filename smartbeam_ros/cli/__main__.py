"""``python -m smartbeam_ros.cli``: the smartbeam command."""
import sys

from . import main

sys.exit(main())
