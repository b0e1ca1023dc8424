"""``grip loadtest``: load-test a running service on this machine (docs/loadtest.md). ``stats`` holds the
shared types and the pure report functions, ``runner`` the asyncio runner and payloads, ``plot`` the PNGs,
``command`` the CLI command; imports go stats <- runner, plot <- command."""
