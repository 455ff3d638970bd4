"""Product commands: serve, users, apikeys."""
