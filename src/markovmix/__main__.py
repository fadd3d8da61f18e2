import sys

from markovmix.cli.app import main

sys.exit(main())
