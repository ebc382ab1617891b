"""The composition root: target and program registries, the CLI verbs, file I/O."""
