import sys

from rig.rigctl import main

# a guard, not only style: a "spawn" child process (controller.program_checker's worker)
# imports the main module again, and must not run rigctl a second time
if __name__ == "__main__":
    sys.exit(main())
