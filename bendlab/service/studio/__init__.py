"""The design studio: the paper's interactive designer as pages of the service (docs/studio.md)."""
