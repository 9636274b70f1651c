"""The bottom layer: validation helpers and shared units, imported by every other layer."""
