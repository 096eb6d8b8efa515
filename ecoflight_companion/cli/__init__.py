"""The command-line programs: parse arguments, call the core, report."""
