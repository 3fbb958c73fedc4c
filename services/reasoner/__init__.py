"""reasoner service."""
