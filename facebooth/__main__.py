import sys

from facebooth.cli._main import main

sys.exit(main())
