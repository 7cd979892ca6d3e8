"""The Franka Research 3 arm as an SDFormat model, generated from Franka's published parameters.

Sources (public, Franka Robotics):
- kinematics: the modified (Craig) Denavit–Hartenberg table of the FR3 robot and interface
  specifications ("Denavit–Hartenberg parameters", FR3 documentation); flange offset 0.107 m;
- joint position, velocity and torque limits: the FR3 "Limits for Franka Research 3" control-parameter
  tables (current tables: q4 max −0.1169, q6 range 0.4398–4.6216);
- link inertials: franka_description, robots/fr3/inertials.yaml (mass, centre of mass and inertia
  about the centre of mass, in the DH link frames).

Geometry is a simplified set of capsules (visual only); contact happens at the instruments, not the arm.
"""

from __future__ import annotations

import numpy as np

# Modified DH per joint i: (a, d, alpha). Link i's frame relative to link i−1 at q_i = 0 is
# Rx(alpha) Tx(a) Tz(d): translation (a, −d sin alpha, d cos alpha), rotation Rx(alpha).
DH = (
    (0.0, 0.333, 0.0),
    (0.0, 0.0, -np.pi / 2),
    (0.0, 0.316, np.pi / 2),
    (0.0825, 0.0, np.pi / 2),
    (-0.0825, 0.384, -np.pi / 2),
    (0.0, 0.0, np.pi / 2),
    (0.088, 0.0, np.pi / 2),
)
FLANGE_OFFSET_M = 0.107

Q_MIN = np.array([-2.9007, -1.8361, -2.9007, -3.0770, -2.8763, 0.4398, -3.0508])
Q_MAX = np.array([2.9007, 1.8361, 2.9007, -0.1169, 2.8763, 4.6216, 3.0508])
V_MAX = np.array([2.62, 2.62, 2.62, 2.62, 5.26, 4.18, 5.26])
TORQUE_MAX = np.array([87.0, 87.0, 87.0, 87.0, 12.0, 12.0, 12.0])
ACCELERATION_MAX = 10.0  # rad/s², all joints.
# Reflected rotor inertia per axis (kg·m²), Franka's FR3 values as quoted in Drake's franka_description
# README; modelled as rotor inertia with gear ratio 1.
REFLECTED_INERTIA = np.array([0.605721456, 0.605721456, 0.462474144, 0.462474144,
                              0.205544064, 0.205544064, 0.205544064])

# franka_description robots/fr3/inertials.yaml: link -> (mass, com xyz, (ixx, ixy, ixz, iyy, iyz, izz)).
INERTIALS = {
    0: (2.3966, (-0.0172, 0.0004, 0.0745), (0.0090, 0.0, 0.0020, 0.0115, 0.0, 0.0085)),
    1: (2.9274653454, (0.0000004128, -0.0181251324, -0.0386035970),
        (0.023927316485107913, 1.3317903455714081e-05, -0.00011404774918616684,
         0.0224821613275756, -0.0019950320628240115, 0.006350098258530016)),
    2: (2.9355370338, (0.0031828864, -0.0743221644, 0.0088146084),
        (0.041938946257609425, 0.00020257331521090626, 0.004077784227179924,
         0.02514514885014724, -0.0042252158006570156, 0.06170214472888839)),
    3: (2.2449013699, (0.0407015686, -0.0048200565, -0.0289730823),
        (0.02410142547240885, 0.002404694559042109, -0.002856269270114313,
         0.01974053266708178, -0.002104212683891874, 0.019044494482244823)),
    4: (2.6155955791, (-0.0459100965, 0.0630492960, -0.0085187868),
        (0.03452998321913202, 0.01322552265982813, 0.01015142998484113,
         0.028881621933049058, -0.0009762833870704552, 0.04125471171146641)),
    5: (2.3271207594, (-0.0016039605, 0.0292536262, -0.0972965990),
        (0.051610278463662895, -0.005715173387783472, -0.0035673167625872135,
         0.04787729713371481, 0.010673985108535986, 0.016423625579357254)),
    6: (1.8170376524, (0.0597131221, -0.0410294666, -0.0101692726),
        (0.005412333594383447, 0.006193456360285834, 0.0014219289306117652,
         0.014058329545509979, -0.0013140753741120031, 0.016080817924212554)),
    7: (0.6271432862, (0.0045225817, 0.0086261921, -0.0161633251),
        (0.00021092389150104718, -2.433299114461931e-05, 4.564480393778983e-05,
         0.00017718568002411474, 8.744070223226438e-05, 5.993190599659971e-05)),
}

_LINK_RGBA = "0.92 0.92 0.92 1"
_JOINT_RGBA = "0.25 0.25 0.28 1"


def _inertial_xml(link: int) -> str:
    mass, com, (ixx, ixy, ixz, iyy, iyz, izz) = INERTIALS[link]
    return f"""
      <inertial>
        <pose>{com[0]} {com[1]} {com[2]} 0 0 0</pose>
        <mass>{mass}</mass>
        <inertia><ixx>{ixx}</ixx><ixy>{ixy}</ixy><ixz>{ixz}</ixz><iyy>{iyy}</iyy><iyz>{iyz}</iyz><izz>{izz}</izz></inertia>
      </inertial>"""


def _capsule_between(name: str, p0, p1, radius: float, rgba: str) -> str:
    """A visual capsule from p0 to p1 (link-frame points)."""
    p0, p1 = np.asarray(p0, float), np.asarray(p1, float)
    axis = p1 - p0
    length = float(np.linalg.norm(axis))
    if length < 1e-6:
        return f"""
      <visual name="{name}"><geometry><sphere><radius>{radius}</radius></sphere></geometry>
        <pose>{p0[0]} {p0[1]} {p0[2]} 0 0 0</pose><material><diffuse>{rgba}</diffuse></material></visual>"""
    z = axis / length
    # Rotation taking +z to the axis, as roll-pitch-yaw.
    pitch = np.arccos(np.clip(z[2], -1, 1))
    yaw = np.arctan2(z[1], z[0])
    mid = (p0 + p1) / 2
    return f"""
      <visual name="{name}">
        <pose>{mid[0]} {mid[1]} {mid[2]} 0 {pitch} {yaw}</pose>
        <geometry><capsule><radius>{radius}</radius><length>{length}</length></capsule></geometry>
        <material><diffuse>{rgba}</diffuse></material>
      </visual>"""


def _link_origin_in_parent(i: int) -> np.ndarray:
    a, d, alpha = DH[i - 1]
    return np.array([a, -d * np.sin(alpha), d * np.cos(alpha)])


def fr3_sdf(model_name: str = "fr3") -> str:
    """SDFormat text of the FR3 arm: links fr3_link0..fr3_link7, joints fr3_joint1..7, frame fr3_flange."""
    links = []
    joints = []
    radii = [0.075, 0.065, 0.065, 0.06, 0.06, 0.055, 0.05, 0.045]
    for i in range(8):
        visuals = []
        if i < 7:
            # Draw the segment from this link's origin to the next joint's origin (in this frame).
            p_next = _link_origin_in_parent(i + 1) if i + 1 <= 7 else np.zeros(3)
            visuals.append(_capsule_between(f"segment{i}", [0, 0, 0], p_next, radii[i], _LINK_RGBA))
            visuals.append(_capsule_between(
                f"joint{i + 1}_housing", [0, 0, -0.05] if i else [0, 0, 0.28], [0, 0, 0.05] if i else [0, 0, 0.38],
                radii[i] * 1.05, _JOINT_RGBA) if i else "")
        else:
            visuals.append(_capsule_between("wrist", [0, 0, 0], [0, 0, FLANGE_OFFSET_M - 0.02], radii[i],
                                            _JOINT_RGBA))
        pose = ""
        if i > 0:
            a, d, alpha = DH[i - 1]
            p = _link_origin_in_parent(i)
            pose = f'<pose relative_to="fr3_link{i - 1}">{p[0]} {p[1]} {p[2]} {alpha} 0 0</pose>'
        links.append(f"""
    <link name="fr3_link{i}">
      {pose}{_inertial_xml(i)}{''.join(visuals)}
    </link>""")
        if i > 0:
            k = i - 1
            joints.append(f"""
    <joint name="fr3_joint{i}" type="revolute">
      <parent>fr3_link{i - 1}</parent>
      <child>fr3_link{i}</child>
      <axis>
        <xyz>0 0 1</xyz>
        <limit><lower>{Q_MIN[k]}</lower><upper>{Q_MAX[k]}</upper>
          <effort>{TORQUE_MAX[k]}</effort><velocity>{V_MAX[k]}</velocity></limit>
        <dynamics><damping>0.5</damping></dynamics>
      </axis>
      <drake:rotor_inertia>{REFLECTED_INERTIA[k]}</drake:rotor_inertia>
      <drake:gear_ratio>1.0</drake:gear_ratio>
    </joint>""")
    return f"""<?xml version="1.0"?>
<!-- Generated by lapdrake.modeling.fr3 (python -m lapdrake.modeling.generate). Sources in that module. -->
<sdf version="1.9" xmlns:drake="http://drake.mit.edu">
  <model name="{model_name}">{''.join(links)}{''.join(joints)}
    <frame name="fr3_flange" attached_to="fr3_link7">
      <pose relative_to="fr3_link7">0 0 {FLANGE_OFFSET_M} 0 0 0</pose>
    </frame>
  </model>
</sdf>
"""


def forward_kinematics_flange(q) -> np.ndarray:
    """4×4 pose of the flange in the base (link0) frame, straight from the DH table (for checks)."""
    X = np.eye(4)
    for (a, d, alpha), qi in zip(DH, q):
        ca, sa, cq, sq = np.cos(alpha), np.sin(alpha), np.cos(qi), np.sin(qi)
        Rx = np.array([[1, 0, 0, 0], [0, ca, -sa, 0], [0, sa, ca, 0], [0, 0, 0, 1]])
        Tx = np.eye(4); Tx[0, 3] = a
        Rz = np.array([[cq, -sq, 0, 0], [sq, cq, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]])
        Tz = np.eye(4); Tz[2, 3] = d
        X = X @ Rx @ Tx @ Rz @ Tz
    F = np.eye(4); F[2, 3] = FLANGE_OFFSET_M
    return X @ F
