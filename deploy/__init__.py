"""deploy: supervisor and topology of the sarl services."""
