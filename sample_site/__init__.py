"""A generated heritage site with ground truth, and `fortezza evaluate`.

Only this package reads `ground_truth/`; nothing in reconstruct/, overlays/ or
viewer/ imports it.
"""
