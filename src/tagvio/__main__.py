import sys

from tagvio.cli.main import main

sys.exit(main())
