"""Units shared by the core: integer nanoseconds per second (stamps and clocks are ns)."""

NS = 1_000_000_000
