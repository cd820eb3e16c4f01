"""The recorder and player nodes."""
