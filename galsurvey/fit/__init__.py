"""Classical profile fits with pyimfit (Imfit): the baseline beside the CNN."""
