"""Static files of the harness (MJCF model, Foxglove layout), shipped as package data."""

__all__: list[str] = []
