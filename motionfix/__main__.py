"""``python -m motionfix``: the command line (:mod:`motionfix.app.cli`; part of the application floor)."""
import sys

from motionfix.app.cli import main

sys.exit(main())
