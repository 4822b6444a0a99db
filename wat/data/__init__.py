"""Data: skeleton, synthetic generator, dataset, samplers."""
