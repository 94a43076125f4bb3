"""One module per `rovshield` subcommand (see shield.cli)."""
