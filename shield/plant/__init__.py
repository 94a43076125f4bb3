"""shield/plant."""
