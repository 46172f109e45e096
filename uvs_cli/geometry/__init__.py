"""geometry layer of uvs."""
