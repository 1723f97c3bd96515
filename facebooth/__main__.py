import sys

from facebooth._cli import main

sys.exit(main())
