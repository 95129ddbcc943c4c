"""Analysis of run folders: loading, human-normalized scores, curves, scaling plots, t-SNE.

Its commands (``python -m analysis.<command>``) need the 'analysis' extra; this package, imported before a
command's own imports run, checks it first, so that without it even ``--help`` ends in one line naming it.
"""
from unizero_mt.extras import require_for_command

COMMANDS = {  # command -> the extra's modules it imports, itself or through the modules it uses
    "analysis.curves": ("matplotlib", "scipy"),
    "analysis.health": ("matplotlib",),
    "analysis.learning_check": ("matplotlib", "scipy"),
    "analysis.scaling": ("matplotlib", "scipy"),
    "analysis.scores": ("scipy",),
    "analysis.study": ("matplotlib", "scipy", "sklearn", "threadpoolctl"),
    "analysis.tsne": ("matplotlib", "sklearn", "threadpoolctl"),
}
require_for_command(COMMANDS, "analysis")
