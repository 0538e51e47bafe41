"""Depth-image metrics, the non-learnt references (fillers) and the scoreboard."""
