"""MCAP recordings (JSON messages with JSON Schema) and reading them back."""
