"""ehcli's built-in plugins: the paper's controllers and friction models.

Registered through entry points in this distribution's pyproject.toml,
exactly as a third-party plugin would be; copy this layout for your own.
"""
