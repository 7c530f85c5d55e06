//! The scripted human hand of the demonstrations: a wrist and palm, a thumb and an index finger
//! that pinch by curling (hinges at their metacarpophalangeal joints), three curled fingers for
//! the eye. Its frame follows the robot end effector's convention (z along the approach, the
//! pinch across y, the pinch point at the origin), so the same scripted plan drives either.
//!
//! Its landmark sites are MediaPipe's first nine hand landmarks: 0 wrist, 1-4 thumb (CMC, MCP,
//! IP, tip), 5-8 index finger (MCP, PIP, DIP, tip): the points Point Policy maps to the robot
//! (DESIGN 6). Open, the tips are 9 cm apart (above the 7 cm "closed" threshold); around an
//! object 4-5 cm wide they come within it.

/// Landmark sites in MediaPipe order.
pub const LANDMARKS: [&str; 9] = [
    "lm_wrist",
    "lm_thumb_cmc",
    "lm_thumb_mcp",
    "lm_thumb_ip",
    "lm_thumb_tip",
    "lm_index_mcp",
    "lm_index_pip",
    "lm_index_dip",
    "lm_index_tip",
];

/// Curl range of the thumb and index hinges (rad): 0 open, 0.6 fingertips together.
pub const CURL_RANGE: &str = "0 0.6";
pub const CURL_CLOSED_RAD: f64 = 0.6;

/// The hand body, its mocap target named like the robot's (`ee_target`).
pub fn human_hand_xml() -> String {
    let finger = |name: &str, s: f64, axis: f64| {
        format!(
            r#"      <body name="{name}" pos="0 {my} -0.085" gravcomp="1">
        <joint name="{name}" type="hinge" axis="{axis} 0 0" range="0 0.6" damping="0.3" armature="0.002"/>
        <geom type="capsule" fromto="0 0 0 0 {py} 0.035" size="0.0085" material="skin" mass="0.01"/>
        <geom type="capsule" fromto="0 {py} 0.035 0 {dy} 0.060" size="0.0078" material="skin" mass="0.008"/>
        <geom name="{name}_pad" class="pad" type="capsule" fromto="0 {dy} 0.060 0 {dy} 0.080" size="0.007" material="skin" mass="0.006"/>
        <site name="{mcp}" pos="0 0 0" size="0.003" rgba="0 0 0 0"/>
        <site name="{pip}" pos="0 {py} 0.035" size="0.003" rgba="0 0 0 0"/>
        <site name="{dip}" pos="0 {dy} 0.060" size="0.003" rgba="0 0 0 0"/>
        <site name="{tip}" pos="0 {dy} 0.083" size="0.003" rgba="0 0 0 0"/>
      </body>
"#,
            my = s * 0.03,
            py = s * 0.012,
            dy = s * 0.016,
            mcp = if s > 0.0 {
                "lm_index_mcp"
            } else {
                "lm_thumb_mcp"
            },
            // The thumb has one joint fewer: its IP sits where the index finger's PIP does.
            pip = if s > 0.0 {
                "lm_index_pip"
            } else {
                "lm_thumb_ip"
            },
            dip = if s > 0.0 {
                "lm_index_dip"
            } else {
                "thumb_distal"
            },
            tip = if s > 0.0 {
                "lm_index_tip"
            } else {
                "lm_thumb_tip"
            },
        )
    };
    format!(
        r#"    <body name="ee_target" mocap="true" pos="0.45 0 0.3" quat="0 1 0 0"/>
    <body name="human_hand" pos="0.45 0 0.3" quat="0 1 0 0" gravcomp="1">
      <freejoint name="human_hand"/>
      <inertial pos="0 0 -0.13" mass="0.4" diaginertia="0.001 0.001 0.0005"/>
      <geom name="palm" type="box" pos="0 0 -0.125" size="0.013 0.042 0.042" material="skin" mass="0"/>
      <geom class="visual" type="capsule" fromto="0 0 -0.17 0 0 -0.33" size="0.027" material="skin"/>
      <geom class="visual" type="capsule" fromto="0 0 -0.27 0 0 -0.40" size="0.029" rgba="0.25 0.3 0.45 1"/>
      <geom class="visual" type="capsule" fromto="0.012 0.012 -0.085 0.03 0.010 -0.075" size="0.008" material="skin"/>
      <geom class="visual" type="capsule" fromto="0.012 -0.004 -0.085 0.03 -0.004 -0.075" size="0.008" material="skin"/>
      <geom class="visual" type="capsule" fromto="0.012 -0.018 -0.088 0.028 -0.018 -0.08" size="0.007" material="skin"/>
      <site name="lm_wrist" pos="0 0 -0.17" size="0.003" rgba="0 0 0 0"/>
      <site name="lm_thumb_cmc" pos="0 -0.028 -0.14" size="0.003" rgba="0 0 0 0"/>
{index}{thumb}    </body>
"#,
        index = finger("index", 1.0, 1.0),
        thumb = finger("thumb", -1.0, -1.0),
    )
}
