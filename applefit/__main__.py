import sys

from applefit.cli import main

sys.exit(main())
