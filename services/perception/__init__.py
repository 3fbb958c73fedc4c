"""perception service: part masks, numbered prompts, refinement, 3-D lifting, tracking (see README.md)."""
