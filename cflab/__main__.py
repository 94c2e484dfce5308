import sys

from cflab.cli import main

sys.exit(main())
