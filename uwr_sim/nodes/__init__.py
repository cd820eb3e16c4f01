"""The sim, station bridge and fault relay nodes."""
