# vision_node: the microsphere centroid finder (xyt_vision/vision_node.py).
# Radii are for the paper's 200.9 um sphere at 0.9379 um/px (107 px radius).
vision_node:
  ros__parameters:
    threshold_method: otsu     # otsu | fixed
    threshold: 0.5             # [fraction of full scale] used when threshold_method is fixed
    roi: [0, 0, 0, 0]          # [px] x_offset, y_offset, width, height; all 0 = whole image
    min_radius_px: 80.0        # [px]
    max_radius_px: 135.0       # [px]
    min_circularity: 0.8       # [1] 4 pi A / P^2 of the exterior contour
    min_contrast: 0.05         # [fraction of full scale]
    refine: edge               # edge | moments | none
    bit_depth: 0               # significant bits of mono16 data; 0 = from the encoding
    queue_size: 2              # frames waiting; beyond it the oldest is dropped
