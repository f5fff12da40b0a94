"""The `inspect` command line: thin typer commands over the library."""
