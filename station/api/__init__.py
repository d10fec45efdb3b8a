"""The REST API: routers per resource under :mod:`station.api.routes`."""
