"""Learning: dataset, FCRN model, losses, prior, training, the predictor."""
