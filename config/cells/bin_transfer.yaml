# Cell description: one KUKA LBR iiwa 14 with a suction tool, two bins, two fixed RGB-D cameras.
# Read by every node through cell_core.description (schema and checks: docs/cell_description.md).
#
# Conventions (REP-103): SI units, right-handed frames, angles in radians unless a key says _deg.
# `world` is the table top under the robot base: z up, x forward from the robot.
#
# Fixed transforms (there is no tf2 on the registries) are written as
#   {parent_frame: <frame>, translation_m: [x, y, z], rotation_rpy_rad: [roll, pitch, yaw]}
# meaning: the child frame's origin is at translation_m in parent_frame, and its axes are the
# parent's rotated by R = Rz(yaw) * Ry(pitch) * Rx(roll) (fixed axes, as in URDF <origin rpy>).
schema_version: 1
name: bin_transfer

world_frame: world

# Every entry is one arm. A later cell may list two; names must be unique.
arms:
  - name: iiwa
    # Path relative to this package's share directory (models/ is installed beside config/).
    urdf: models/kuka_iiwa14/model.urdf
    base_link: lbr_iiwa_link_0
    flange_link: lbr_iiwa_link_7
    base_pose:
      parent_frame: world
      translation_m: [0.0, 0.0, 0.0]
      rotation_rpy_rad: [0.0, 0.0, 0.0]
    joint_names: [lbr_iiwa_joint_1, lbr_iiwa_joint_2, lbr_iiwa_joint_3, lbr_iiwa_joint_4,
                  lbr_iiwa_joint_5, lbr_iiwa_joint_6, lbr_iiwa_joint_7]
    # KUKA LBR iiwa 14 R820 data sheet: 85, 85, 100, 75, 130, 135, 135 deg/s.
    velocity_limits_deg_s: [85.0, 85.0, 100.0, 75.0, 130.0, 135.0, 135.0]
    # KUKA publishes no acceleration limits; every throughput figure is quoted at these [rad/s^2].
    acceleration_limits_rad_s2: [10.0, 10.0, 10.0, 10.0, 10.0, 10.0, 10.0]
    # Configuration the simulator starts in [rad]: the tool pointing down 0.58 m over the table
    # between the bins, out of both cameras' views of them wherever the scene puts the bins
    # (task_node/camera_view.py), so both look before the arm first moves.
    home_positions_rad: [0.0, 0.1, 0.0, -1.2, 0.0, 1.84, 0.0]
    end_effector: suction_cup
    # Where the tool is mounted: the iiwa 14 media flange is 45 mm along link 7's z axis.
    tool_mount:
      parent_frame: lbr_iiwa_link_7
      translation_m: [0.0, 0.0, 0.045]
      rotation_rpy_rad: [0.0, 0.0, 0.0]

# End effectors by name. `type` selects the model (suction today; spade and parallel_gripper are
# reserved names for the later task programs and are refused until they are implemented).
end_effectors:
  suction_cup:
    type: suction
    # A cylindrical extrusion from the flange, ending in a compliant bellows cup.
    extrusion_length_m: 0.16      # flange to the top of the cup [m]
    extrusion_radius_m: 0.018     # [m]
    cup_height_m: 0.02            # top of the cup to its lip [m]; the tool frame is at the lip
    cup_diameter_m: 0.03          # lip diameter [m]
    compliance_m: 0.008           # how far the bellows compresses or reaches to a surface [m]
    max_holding_force_n: 40.0     # pull-off force at the rated vacuum [N] (30 mm cup, -0.6 bar)
    seal_rim_fraction: 0.85       # share of the lip that must touch one surface to seal [1]
    seal_max_tilt_deg: 15.0       # largest tilt of the lip's contact plane to the cup axis [deg]

table:
  size_m: [1.6, 1.6, 0.04]        # x, y, thickness [m]; its top face is the world z = 0 plane
  center_xy_m: [0.3, 0.0]         # centre of the top face in world [m]

# Where the tool reaches straight down to the bin floors: 0.35 to 0.76 m from the base (an
# iiwa 14 R820 wrist centre then stays within 0.74 m of joint 2; the planner has the last word).
# Bin centres sit inside it, perception offers picks only inside it. Poses are of the bin's
# floor centre on the table; yaw turns the bin's x (length) axis.
reach_annulus_m: [0.35, 0.76]
bins:
  source:
    center_xy_m: [0.4366, -0.3664]  # 0.57 m from the base at -40 deg [m]
    yaw_deg: 50.0                    # [deg]
    inner_size_m: [0.44, 0.32, 0.16] # inner length, width, height [m]
    wall_thickness_m: 0.01           # [m]
    floor_thickness_m: 0.01          # [m]
    # Per scene the simulator draws uniformly within nominal +- these.
    randomize:
      center_xy_m: [0.03, 0.03]      # [m]
      yaw_deg: 8.0                   # [deg]
      inner_size_m: [0.03, 0.03, 0.0]  # [m]
  target:
    center_xy_m: [0.4366, 0.3664]
    yaw_deg: 130.0
    inner_size_m: [0.44, 0.32, 0.16]
    wall_thickness_m: 0.01
    floor_thickness_m: 0.01
    randomize:
      center_xy_m: [0.03, 0.03]
      yaw_deg: 8.0
      inner_size_m: [0.03, 0.03, 0.0]

# The objects the simulator drops into the source bin. Sizes are full extents [m].
objects:
  catalogue:
    cube:         {shape: box, size_m: [0.05, 0.05, 0.05], mass_kg: 0.08, color_rgb: [0.85, 0.20, 0.15]}
    soap_bar:     {shape: box, size_m: [0.09, 0.06, 0.035], mass_kg: 0.12, color_rgb: [0.20, 0.55, 0.85]}
    tea_box:      {shape: box, size_m: [0.14, 0.08, 0.06], mass_kg: 0.15, color_rgb: [0.15, 0.65, 0.30]}
    cereal_box:   {shape: box, size_m: [0.20, 0.14, 0.05], mass_kg: 0.35, color_rgb: [0.95, 0.75, 0.10]}
    shoe_box:     {shape: box, size_m: [0.25, 0.15, 0.10], mass_kg: 0.60, color_rgb: [0.55, 0.35, 0.20]}
    can:          {shape: cylinder, radius_m: 0.033, height_m: 0.12, mass_kg: 0.35, color_rgb: [0.75, 0.75, 0.80]}
    jar:          {shape: cylinder, radius_m: 0.045, height_m: 0.09, mass_kg: 0.40, color_rgb: [0.60, 0.20, 0.60]}
  # How many of each the simulator drops by default (a different total keeps these proportions).
  default_mix: {cube: 2, soap_bar: 2, tea_box: 2, cereal_box: 1, shoe_box: 1, can: 2, jar: 2}

# One RGB-D camera over each bin (RealSense D435-like; depth is aligned to color).
cameras:
  source_camera:
    looks_at_bin: source
    # A D435 color mode (424x240 at 6 Hz): one render costs ~30 ms on this machine's CPU.
    resolution_px: [424, 240]        # width, height [px]
    intrinsics: {fx_px: 303.0, fy_px: 303.0, cx_px: 211.5, cy_px: 119.5}
    depth_range_m: [0.2, 3.0]        # valid depth [m]; outside reads 0 (invalid)
    rate_hz: 6.0                     # publication rate, sim time [Hz]
    # Pose of the color optical frame (z forward, x right, y down).
    extrinsics:
      parent_frame: world
      translation_m: [0.6052, -0.5078, 0.95]
      rotation_rpy_rad: [-2.90687, 0.0, 0.87266]
    depth_noise:
      enabled: true
      # D435 RMS error model: sigma_z = z^2 * subpixel_px / (focal_px * baseline_m).
      subpixel_px: 0.08              # [px]
      stereo_focal_px: 447.0         # depth imager focal length at 848x480 [px]
      baseline_m: 0.05               # [m]
      edge_dropout_probability: 0.5  # chance a pixel on a depth edge reads 0 [1]
      edge_threshold_m: 0.02         # depth step that counts as an edge [m]
      random_dropout_probability: 0.002  # chance any pixel reads 0 [1]
  target_camera:
    looks_at_bin: target
    resolution_px: [424, 240]
    intrinsics: {fx_px: 303.0, fy_px: 303.0, cx_px: 211.5, cy_px: 119.5}
    depth_range_m: [0.2, 3.0]
    rate_hz: 6.0
    extrinsics:
      parent_frame: world
      translation_m: [0.6052, 0.5078, 0.95]
      rotation_rpy_rad: [-2.90687, 0.0, 2.26893]
    depth_noise:
      enabled: true
      subpixel_px: 0.08
      stereo_focal_px: 447.0
      baseline_m: 0.05
      edge_dropout_probability: 0.5
      edge_threshold_m: 0.02
      random_dropout_probability: 0.002
