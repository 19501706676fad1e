"""The ``msd700d`` subcommands (the edge: files, processes, the terminal)."""
