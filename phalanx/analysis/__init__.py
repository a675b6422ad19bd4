"""Reports and figures computed from recordings."""
