import sys

from loopgel_cli.main import main

sys.exit(main())
