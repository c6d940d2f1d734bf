"""Simulated HST/CANDELS skies: priors, PSF, noise, stamp sets and mosaics."""
