import sys

from orbitsight.cli import main

sys.exit(main())
