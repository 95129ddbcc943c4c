"""Analysis of run folders: loading, human-normalized scores, curves, scaling plots, t-SNE."""
