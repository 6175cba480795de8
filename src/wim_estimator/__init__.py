"""Axle-load estimation from instrumented sleepers (seed section 4)."""
