# One sample collected by a calibration or validation sequence, published as it
# is collected (and appended to the session's dataset file) so a session can
# be recorded and replayed.

std_msgs/Header header     # time the joints were read (after the stages settled)
string sequence            # "scale", "self", "classical" or "validate"
uint32 index               # running sample number within the session, from 0
uint32 pose                # pose / test-point number this sample belongs to
uint32 cycle               # repetition (scale path, ISO 9283 cycle), from 0
float64 x                  # [m] X joint reading (encoder)
float64 y                  # [m] Y joint reading (encoder)
float64 theta              # [rad] Theta joint reading (encoder)
bool has_centroid          # true when u, v hold a measured centroid
float64 u                  # [px] centroid column (NaN when has_centroid is false)
float64 v                  # [px] centroid row (NaN when has_centroid is false)
float64 servo_error        # [px] distance to the servo target when recorded (NaN if not servoed)
