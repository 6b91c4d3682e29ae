"""All writes go through here: each function changes rows and records the audit entry in the same
transaction, then commits (or, on error, rolls back, so nothing is half-written)."""
