"""control layer of uvs."""
