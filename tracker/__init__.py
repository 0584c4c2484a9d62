"""Real-time markerless motion capture from a single depth camera."""
