"""Detection of a survey run: :mod:`.tiles` (the tile grid, halos and the owner rule) and :mod:`.segment`
(background, photutils detection and deblending, the sources' measurements)."""
