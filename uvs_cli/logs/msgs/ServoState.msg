# uvs_msgs/ServoState: one frame of the uncalibrated visual servo (SPEC §7).
# Equation numbers are those of Hu, MacKunis, Gans and Dixon.
std_msgs/Header header
# false when the frame gave no command (the command is then zero, phi unchanged)
bool valid
# "ok", or why not: no_target, degenerate_vanishing_points, bad_image, gap, ...
string status
# translation error (26)-(27): [u_i - u_i*, v_i - v_i*, -ln alpha_i]
float64[3] e
# measurable quaternion (21)-(22)
float64 q0
float64[3] qv
# Rbar = A R A^-1 (11)-(16), row-major
float64[9] rbar
# depth ratios z*/z_i of O_1..O_4
float64[4] alpha
# u, v of O_1..O_4
float64[8] points
# homogeneous unit vanishing points, 3 per family in the target's order
float64[] vanishing_points
# adaptive estimates (41) after this frame's update, SPEC §3 regressor order
float64[15] phi1
float64[13] phi2
float64[5] phi3
