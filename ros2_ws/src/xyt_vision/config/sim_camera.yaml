# sim_camera: the simulated microscope camera (xyt_vision/sim_camera.py).
# Camera truth (eq. 8): the paper's classical calibration (Table III) and lambda (eq. 7).
sim_camera:
  ros__parameters:
    frame_rate: 7.5            # [Hz, node clock]
    scale: 0.9379e-6           # [m/px] lambda
    zeta: -0.025               # [rad]
    u0: 841.093                # [px]
    v0: 157.548                # [px]
    width: 1024                # [px]
    height: 768                # [px]
    frame_id: camera
    sphere_diameter: 200.9e-6  # [m]
    blur_sigma_px: 1.2         # [px]
    illumination: 0.75         # [fraction of full scale] at the image centre
    vignetting: 0.12           # [1] fall-off at the corners
    gradient_u: 0.06           # [1] left to right
    gradient_v: -0.04          # [1] top to bottom
    photon_noise: true
    full_well_e: 10000.0       # [e-]
    read_noise_e: 12.0         # [e-]
    bit_depth: 8               # 8 -> mono8, 9..16 -> mono16
    seed: 0
    # dust: [u, v, radius_px, opacity, ...]  second_particle: [u, v]   (px)
