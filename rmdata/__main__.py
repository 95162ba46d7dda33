import sys

from rmdata.cli.main import main

sys.exit(main())
