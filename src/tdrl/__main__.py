import sys

from tdrl.cli import main

sys.exit(main())
