import sys

from markovmix.cli._main import main

sys.exit(main())
