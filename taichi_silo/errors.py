"""Errors a user can cause and the exit codes they end with (imported by every module; imports nothing of ours).

- ``UsageError``: bad input (a scene key out of range, an unknown scene, an unwritable folder, a backend that is
  not there).  The CLI prints its one line and exits ``EXIT_USAGE``; the Python API raises it.
- ``EXIT_UNSTABLE``: a run stopped by a guard; ``EXIT_INTERRUPTED``: Ctrl-C or SIGTERM.  Either way the levels
  measured so far are written.
"""

EXIT_USAGE = 2
EXIT_UNSTABLE = 3
EXIT_INTERRUPTED = 130


class UsageError(Exception):
    """Bad input: the message is one line that names the file, the key and the value and says what is allowed."""
