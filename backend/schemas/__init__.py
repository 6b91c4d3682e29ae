"""Request and response bodies, apart from the ORM models (one module per resource)."""
