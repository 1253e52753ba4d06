import sys

from flowkit_motion.cli import main

sys.exit(main())
