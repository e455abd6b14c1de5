# The microsphere found (or not) in one camera image.
# Image frame: u to the right, v down, in pixels, origin at the centre of the
# top-left pixel. Published by xyt_vision/vision_node for every processed frame.

std_msgs/Header header     # stamp and frame_id copied from the image the centroid was found in
bool found                 # true when exactly one sphere, clear of the border, was found
float64 u                  # [px] refined (sub-pixel) centroid, column
float64 v                  # [px] refined (sub-pixel) centroid, row
float64 u_binary           # [px] plain binary-blob centroid (the paper's method), column
float64 v_binary           # [px] plain binary-blob centroid (the paper's method), row
float64 radius             # [px] radius of the circle of the same area as the blob
float64 circularity        # [1] 4*pi*area/perimeter^2 of the exterior contour (1 = disc)
float64 contrast           # [1] (background - sphere) grey level, as a fraction of full scale
string reason              # empty when found; otherwise why not ("no sphere", "2 blobs", "touches border", ...)
