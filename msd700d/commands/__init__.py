"""The command-line programs: msd700d's subcommands and msd700ctl."""
