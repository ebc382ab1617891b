"""Configuration: the YAML files validated once into one frozen tree; every error names its key."""
