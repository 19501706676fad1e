"""The command-line commands of msd700d, one module each."""
