"""logs layer of uvs."""
