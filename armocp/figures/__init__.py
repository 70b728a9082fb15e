"""Figures: one module per family, each with ``draw(out_dir, **options) -> list[Path]``.

The modules hold no physics: they call the model's public functions and plot the result.
``armocp figure NAME --out DIR`` dispatches here through :data:`FIGURES`.
"""

# figure name on the command line -> module in this package
FIGURES = {
    "muscle": "muscle",
    "spindle": "spindle",
    "gto": "gto",
    "moment-arms": "moment_arms",
    "paths": "paths",
}
