"""vision layer of uvs."""
