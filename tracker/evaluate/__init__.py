"""Scoring results against ground truth: joint errors, P@10cm, markers, left/right flips."""
