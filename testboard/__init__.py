"""testboard package."""
