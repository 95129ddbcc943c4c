"""Tasks: the game registry with reference scores, suites, and environment factories."""
