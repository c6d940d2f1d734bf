"""Classical profile fits with pyimfit (Imfit): the baseline beside the CNN.

``imfit`` (what both fits share) ← ``sersic``, ``bulge_disk`` (one stamp each) ←
``dispatch`` (a fit by model name, the ``fit_*`` columns, the baseline sample) ←
``guarded`` (a fit with a wall-time limit, in a child process) ← ``batch`` (many stamps in
parallel processes). Each module imports only those to its left.
"""
