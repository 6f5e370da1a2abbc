<!--
  Kinova Gen3 7-DOF holding a cup, written from the published kinematics
  (Kinova Gen3 user guide; numbers in /work/shared/DESIGN.md). All body frames
  are world-aligned at the zero pose (arm straight up); each body's origin is on
  its joint axis. Links are primitives: light-grey shells, black actuator rings.
  Masses follow Kinova's published link masses; inertias are those of solid
  cylinders of the link's size. Gravity is compensated (gravcomp), as the real
  arm's controller does, so the position servos track without static error.
  Arm geoms do not collide: the study needs the arm to follow its IK target, and
  the target is kept above the table by the IK's workspace clamp instead.
  Site "ee" is the cup's bottom centre; the study's planar task plane
  (study/tasks.py PLANAR_FRAME, z = 0.10) is 2 mm above the board "task_board",
  so the path drawn on the plane and the cup's bottom show just above it.
-->
<mujoco model="kinova_gen3_cup">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.002" integrator="implicitfast"/>

  <visual>
    <global offwidth="1280" offheight="720"/>
    <headlight ambient="0.35 0.35 0.35" diffuse="0.5 0.5 0.5"/>
  </visual>

  <asset>
    <texture name="grid" type="2d" builtin="checker" width="256" height="256"
             rgb1="0.82 0.84 0.86" rgb2="0.76 0.78 0.80"/>
    <material name="floor" texture="grid" texrepeat="6 6"/>
    <material name="shell" rgba="0.86 0.87 0.89 1" specular="0.4" shininess="0.6"/>
    <material name="ring" rgba="0.12 0.12 0.14 1" specular="0.3"/>
    <material name="ring_accent" rgba="0.28 0.30 0.34 1"/>
    <material name="gripper" rgba="0.18 0.18 0.20 1"/>
    <material name="cup" rgba="0.85 0.33 0.18 1"/>
    <material name="cup_rim" rgba="0.95 0.93 0.88 1"/>
    <material name="table" rgba="0.55 0.42 0.30 1"/>
    <material name="board" rgba="0.93 0.94 0.96 0.9"/>
  </asset>

  <default>
    <default class="visual">
      <geom contype="0" conaffinity="0" group="1"/>
    </default>
    <default class="shell">
      <geom type="capsule" material="shell" contype="0" conaffinity="0" group="1"/>
    </default>
    <default class="ring">
      <geom type="cylinder" material="ring" contype="0" conaffinity="0" group="1"/>
    </default>
    <default class="large">
      <joint damping="0.1" armature="0.12"/>
      <general forcerange="-39 39"/>
    </default>
    <default class="small">
      <joint damping="0.05" armature="0.06"/>
      <general forcerange="-13 13"/>
    </default>
  </default>

  <worldbody>
    <light name="key" pos="1.2 -1.0 2.2" dir="-0.5 0.4 -1" diffuse="0.6 0.6 0.6"/>
    <light name="fill" pos="-1.0 1.0 2.0" dir="0.4 -0.4 -1" diffuse="0.3 0.3 0.3"/>
    <geom name="floor" type="plane" pos="0 0 -0.74" size="3 3 0.1" material="floor"/>
    <!-- Table: top surface at z = 0, the arm is bolted to it. -->
    <geom name="table_top" type="box" pos="0.30 0 -0.02" size="0.55 0.60 0.02" material="table"/>
    <geom name="table_leg_1" class="visual" type="box" pos="0.80 0.55 -0.38" size="0.025 0.025 0.36" material="table"/>
    <geom name="table_leg_2" class="visual" type="box" pos="0.80 -0.55 -0.38" size="0.025 0.025 0.36" material="table"/>
    <geom name="table_leg_3" class="visual" type="box" pos="-0.20 0.55 -0.38" size="0.025 0.025 0.36" material="table"/>
    <geom name="table_leg_4" class="visual" type="box" pos="-0.20 -0.55 -0.38" size="0.025 0.025 0.36" material="table"/>
    <!-- Task board: top face 2 mm under the planar task plane z = 0.10 (task origin x = 0.42). -->
    <geom name="task_board" class="visual" type="box" pos="0.42 0 0.049" size="0.22 0.32 0.049" material="board"/>
    <site name="task_origin" pos="0.42 0 0.10" size="0.004" rgba="0.2 0.4 0.9 1"/>

    <body name="base_link" pos="0 0 0">
      <inertial pos="0 0 0.07" mass="1.697" diaginertia="0.0046 0.0046 0.0021"/>
      <geom name="base_shell" class="ring" size="0.052 0.045" pos="0 0 0.045" material="ring_accent"/>
      <geom name="base_cap" class="shell" type="cylinder" size="0.048 0.034" pos="0 0 0.118"/>

      <body name="shoulder_link" gravcomp="1" pos="0 0 0.15643">
        <joint name="joint_1" class="large" axis="0 0 -1" limited="false"/>
        <inertial pos="0 -0.004 0.06" mass="1.377" diaginertia="0.0046 0.0045 0.0014"/>
        <geom name="shoulder_ring" class="ring" size="0.050 0.012" pos="0 0 0.006"/>
        <geom name="shoulder_shell" class="shell" size="0.046" fromto="0 0 0.02 0 -0.004 0.11"/>
        <geom name="j2_ring" class="ring" size="0.048 0.040" pos="0 -0.02 0.128" euler="1.5708 0 0"/>

        <body name="half_arm_1_link" gravcomp="1" pos="0 -0.00537 0.12838">
          <joint name="joint_2" class="large" axis="0 1 0" range="-2.2497 2.2497"/>
          <inertial pos="0 -0.004 0.10" mass="1.164" diaginertia="0.0113 0.0111 0.0011"/>
          <geom name="half_arm_1_shell" class="shell" size="0.045" fromto="0 -0.003 0.045 0 -0.0064 0.19"/>

          <body name="half_arm_2_link" gravcomp="1" pos="0 -0.00643 0.21039">
            <joint name="joint_3" class="large" axis="0 0 -1" limited="false"/>
            <inertial pos="0 -0.004 0.11" mass="1.164" diaginertia="0.0113 0.0111 0.0011"/>
            <geom name="j3_ring" class="ring" size="0.047 0.012" pos="0 0 0.0"/>
            <geom name="half_arm_2_shell" class="shell" size="0.045" fromto="0 0 0.02 0 -0.0064 0.17"/>
            <geom name="j4_ring" class="ring" size="0.046 0.040" pos="0 -0.018 0.2104" euler="1.5708 0 0"/>

            <body name="forearm_link" gravcomp="1" pos="0 -0.0064 0.2104">
              <joint name="joint_4" class="large" axis="0 1 0" range="-2.5796 2.5796"/>
              <inertial pos="0 -0.004 0.10" mass="0.930" diaginertia="0.0083 0.0083 0.0008"/>
              <geom name="forearm_shell" class="shell" size="0.040" fromto="0 -0.003 0.045 0 -0.0064 0.19"/>

              <body name="spherical_wrist_1_link" gravcomp="1" pos="0 -0.0064 0.2084">
                <joint name="joint_5" class="small" axis="0 0 -1" limited="false"/>
                <inertial pos="0 0 0.05" mass="0.678" diaginertia="0.0016 0.0016 0.0005"/>
                <geom name="j5_ring" class="ring" size="0.037 0.010" pos="0 0 0.0"/>
                <geom name="wrist_1_shell" class="shell" size="0.035" fromto="0 0 0.015 0 0 0.075"/>
                <geom name="j6_ring" class="ring" size="0.036 0.036" pos="0 -0.012 0.1059" euler="1.5708 0 0"/>

                <body name="spherical_wrist_2_link" gravcomp="1" pos="0 0 0.1059">
                  <joint name="joint_6" class="small" axis="0 1 0" range="-2.0997 2.0997"/>
                  <inertial pos="0 0 0.05" mass="0.678" diaginertia="0.0016 0.0016 0.0005"/>
                  <geom name="wrist_2_shell" class="shell" size="0.035" fromto="0 0 0.04 0 0 0.08"/>

                  <body name="bracelet_link" gravcomp="1" pos="0 0 0.1059">
                    <joint name="joint_7" class="small" axis="0 0 -1" limited="false"/>
                    <!-- bracelet, gripper and cup lumped into one rigid body -->
                    <inertial pos="0 0 0.10" mass="1.30" diaginertia="0.0060 0.0060 0.0012"/>
                    <geom name="j7_ring" class="ring" size="0.036 0.010" pos="0 0 0.0"/>
                    <geom name="bracelet_shell" class="shell" type="cylinder" size="0.034 0.022" pos="0 0 0.036"/>
                    <site name="flange" pos="0 0 0.0615" size="0.004" rgba="0.9 0.9 0.2 1"/>
                    <!-- two-finger gripper, tool axis = +z of this body (down when the cup is upright) -->
                    <geom name="gripper_coupling" class="ring" size="0.038 0.012" pos="0 0 0.0735" material="gripper"/>
                    <geom name="gripper_body" class="visual" type="box" size="0.045 0.030 0.030" pos="0 0 0.1155" material="gripper"/>
                    <geom name="finger_left" class="visual" type="box" size="0.008 0.012 0.040" pos="0.046 0 0.180" material="ring_accent"/>
                    <geom name="finger_right" class="visual" type="box" size="0.008 0.012 0.040" pos="-0.046 0 0.180" material="ring_accent"/>
                    <geom name="pad_left" class="visual" type="box" size="0.003 0.011 0.020" pos="0.0368 0 0.195" material="ring"/>
                    <geom name="pad_right" class="visual" type="box" size="0.003 0.011 0.020" pos="-0.0368 0 0.195" material="ring"/>
                    <!-- the cup: opening toward the gripper, bottom away from it -->
                    <geom name="cup_body" class="visual" type="cylinder" size="0.034 0.045" pos="0 0 0.1915" material="cup"/>
                    <geom name="cup_rim" class="visual" type="cylinder" size="0.036 0.004" pos="0 0 0.1505" material="cup_rim"/>
                    <geom name="cup_handle" class="visual" type="capsule" size="0.006" fromto="0 0.050 0.170 0 0.050 0.212" material="cup"/>
                    <geom name="cup_handle_top" class="visual" type="capsule" size="0.006" fromto="0 0.033 0.166 0 0.050 0.170" material="cup"/>
                    <geom name="cup_handle_bottom" class="visual" type="capsule" size="0.006" fromto="0 0.033 0.216 0 0.050 0.212" material="cup"/>
                    <site name="ee" pos="0 0 0.2365" size="0.006" rgba="0.1 0.6 0.2 1"/>
                  </body>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>
  </worldbody>

  <!-- home: cup upright at the planar task origin, elbow up; also the IK's rest posture -->
  <keyframe>
    <key name="home" qpos="-0.0575 0.4734 -0.0016 1.8591 0.0010 0.8091 -0.0596"
         ctrl="-0.0575 0.4734 -0.0016 1.8591 0.0010 0.8091 -0.0596 0 0 0 0 0 0 0"/>
  </keyframe>

  <actuator>
    <position name="pos_1" class="large" kp="2500" joint="joint_1"/>
    <position name="pos_2" class="large" kp="2500" joint="joint_2" ctrlrange="-2.2497 2.2497"/>
    <position name="pos_3" class="large" kp="2500" joint="joint_3"/>
    <position name="pos_4" class="large" kp="2500" joint="joint_4" ctrlrange="-2.5796 2.5796"/>
    <position name="pos_5" class="small" kp="800" joint="joint_5"/>
    <position name="pos_6" class="small" kp="800" joint="joint_6" ctrlrange="-2.0997 2.0997"/>
    <position name="pos_7" class="small" kp="800" joint="joint_7"/>
    <velocity name="vel_1" class="large" kv="120" joint="joint_1"/>
    <velocity name="vel_2" class="large" kv="120" joint="joint_2"/>
    <velocity name="vel_3" class="large" kv="120" joint="joint_3"/>
    <velocity name="vel_4" class="large" kv="120" joint="joint_4"/>
    <velocity name="vel_5" class="small" kv="30" joint="joint_5"/>
    <velocity name="vel_6" class="small" kv="30" joint="joint_6"/>
    <velocity name="vel_7" class="small" kv="30" joint="joint_7"/>
  </actuator>
</mujoco>
