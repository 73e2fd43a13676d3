"""train: MaskablePPO training entry points, configs and callbacks."""
