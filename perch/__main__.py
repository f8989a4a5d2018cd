import sys

from perch.cli import main

sys.exit(main())
