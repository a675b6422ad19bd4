"""The wire: message definitions, key expressions, Zenoh session and access-control config."""
