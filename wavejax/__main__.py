import sys

from wavejax.cli import main

sys.exit(main())
