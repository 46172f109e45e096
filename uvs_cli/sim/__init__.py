"""sim layer of uvs."""
