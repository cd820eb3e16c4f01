"""The controller and trajectory nodes."""
