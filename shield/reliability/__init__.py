"""shield/reliability."""
