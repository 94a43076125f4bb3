"""shield/reach."""
