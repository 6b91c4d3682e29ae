"""The clinic service: FastAPI over ``db`` (see ``backend.main.create_app``)."""
