<!--
  rmdata's MetaWorld stacking scene: MetaWorld's sawyer_pick_place_v3.xml (table, Sawyer arm, mocap weld) with the
  puck replaced by two free 4 cm cubes.

  The include paths are MetaWorld's own, relative to its installed assets/sawyer_xyz/ folder (this file is a copy of
  one that lives there): rmdata.sim.metaworld.stack resolves them against the installed metaworld package when it loads
  this file, so that the table, robot, meshes and textures always come from the metaworld version in use.

  The cubes carry an explicit <inertial>: MetaWorld's compiler settings take inertia from geom groups 4-5 only, and a
  visible (group 1) geom alone would give a massless body ("mass and inertia ... mjMINVAL").
  Contact parameters are those of MetaWorld's pick-place puck, which its gripper grasps reliably.
-->
<mujoco>
    <include file="../scene/basic_scene.xml"/>
    <include file="../objects/assets/block_dependencies.xml"/>
    <include file="../objects/assets/xyz_base_dependencies.xml"/>

    <worldbody>
      <include file="../objects/assets/xyz_base.xml"/>

      <body name="green_cube" pos="0 0.6 0.02">
          <freejoint name="green_cube_joint"/>
          <!-- 0.1 kg; a solid cube's inertia m (2a)^2 / 6 with a = 0.02 m -->
          <inertial pos="0 0 0" mass="0.1" diaginertia="2.67e-05 2.67e-05 2.67e-05"/>
          <geom name="green_cube_geom" type="box" size="0.02 0.02 0.02" rgba="0.15 0.75 0.2 1" group="1"
                contype="1" conaffinity="1" condim="4" friction="1 0.1 0.002" solimp="0.99 0.99 0.01" solref="0.01 1"/>
      </body>

      <body name="blue_cube" pos="0 0.8 0.02">
          <freejoint name="blue_cube_joint"/>
          <inertial pos="0 0 0" mass="0.1" diaginertia="2.67e-05 2.67e-05 2.67e-05"/>
          <geom name="blue_cube_geom" type="box" size="0.02 0.02 0.02" rgba="0.15 0.3 0.85 1" group="1"
                contype="1" conaffinity="1" condim="4" friction="1 0.1 0.002" solimp="0.99 0.99 0.01" solref="0.01 1"/>
      </body>

      <!-- MetaWorld's step() re-places a site named "goal" every step: keep one (the top of the blue cube). -->
      <site name="goal" pos="0 0.8 0.04" size="0.01" rgba="0 0 0.8 1"/>
    </worldbody>

    <actuator>
        <position ctrllimited="true" ctrlrange="-1 1" joint="r_close" kp="400"  user="1"/>
        <position ctrllimited="true" ctrlrange="-1 1" joint="l_close" kp="400"  user="1"/>
    </actuator>
    <equality>
        <weld body1="mocap" body2="hand" solref="0.02 1"></weld>
    </equality>
</mujoco>
