"""Training targets: the laser ground truth and the true scene's inverse depth."""
