"""Signal helpers, the stance handed from segmentation to the models, and synthetic streams."""
