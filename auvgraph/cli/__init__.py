"""The ``auvgraph`` command line (FORMAT.md "Command line"). One module per sub-command."""
