"""The orchard row: trellis, cladodes, fruit and stem (orchard), the occlusion measure and the scene sampler."""
