"""The exit status of every verb: one table."""

EXIT_OK = 0  # completed
EXIT_FAILED = 1  # ran but did not complete (or the target/executor could not be reached)
EXIT_CONFIG = 2  # bad config or arguments: nothing ran
EXIT_FAULT = 3  # ended in a fault (the cell reached its safe state)
EXIT_INTERRUPTED = 130  # Ctrl-C (SIGINT) before the verb finished: the shell's 128 + 2
