"""The wire contract shared by every service: schemas, codec, key expressions, transport, settings."""
