import sys

from loopgel.cli import main

sys.exit(main())
