"""The CNN: architectures, parameter transforms, training and batched prediction."""
