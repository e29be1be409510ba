"""Evaluation against ground truth: correspondence accuracy per cascade stage, the repeated-run protocol."""
