"""One run: its spec, executing it on an instance, its typed record, and its reference."""
