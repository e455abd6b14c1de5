# ISO 9283 pose accuracy (AP) and repeatability (RP) at one test point.
# Coordinates are in the frame of the Validate goal: metres (robot frame) or
# pixels (image frame); ap_m and rp_m are always in metres.

float64 target_a           # [m|px] commanded position, first coordinate
float64 target_b           # [m|px] commanded position, second coordinate
float64 barycentre_a       # [m|px] barycentre of the attained positions, first coordinate
float64 barycentre_b       # [m|px] barycentre of the attained positions, second coordinate
float64[] attained_a       # [m|px] attained positions, one per cycle
float64[] attained_b       # [m|px]
float64 ap                 # [m|px] positioning accuracy: |barycentre - target|
float64 rp                 # [m|px] repeatability: mean distance to barycentre + 3 * its std dev
float64 ap_m               # [m] ap in metres
float64 rp_m               # [m] rp in metres
float64 predicted_sigma_m  # [m] predicted sigma of the tool tip at the point (radial), NaN if unknown
