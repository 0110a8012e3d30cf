import sys

from dicc.cli import main

sys.exit(main())
