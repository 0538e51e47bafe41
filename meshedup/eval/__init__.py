"""Evaluation: fold evaluation, re-fusion of corrected depth, mesh metrics, realism, figures."""
