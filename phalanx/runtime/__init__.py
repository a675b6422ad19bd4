"""The distributed runtime: router, recorder process, launcher."""
