"""Track-vehicle simulator of a railway weigh-in-motion site (seed sections 2-4)."""
