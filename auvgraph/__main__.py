import sys

from auvgraph.cli.main import main

sys.exit(main())
