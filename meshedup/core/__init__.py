"""Configuration, errors, the artefact store, channels, progress, worker pools, device."""
