"""The application layer: what a command runs end to end (the race scenario loop and its
reports, the AGV paper's A/B experiment). It composes the library packages below it and is never
imported by them; ``adaptive_slam.cli`` is a thin layer over it."""
