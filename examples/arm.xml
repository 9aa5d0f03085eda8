<!-- A three-link arm for `oscid identify examples/arm.xml` (README, "Identify your own arm"): a turret on a
     vertical axis (its mass changes no gravity torque: unseen) and two links on parallel horizontal axes. -->
<mujoco model="example_arm">
  <worldbody>
    <body name="turret">
      <joint name="yaw" type="hinge" axis="0 0 1"/>
      <geom type="cylinder" fromto="0 0 0 0 0 0.1" size="0.06" mass="3"/>
      <body name="upper" pos="0 0 0.1">
        <joint name="shoulder" type="hinge" axis="0 1 0"/>
        <geom type="capsule" fromto="0 0 0 0.05 0 0.5" size="0.04" mass="2"/>
        <body name="fore" pos="0.05 0 0.5">
          <joint name="elbow" type="hinge" axis="0 1 0"/>
          <geom type="capsule" fromto="0 0 0 0 0.03 0.4" size="0.03" mass="1.2"/>
        </body>
      </body>
    </body>
  </worldbody>
</mujoco>
