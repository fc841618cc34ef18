<!--
  The paper's planar two-link arm (SPEC section 2; deploy/scenarios/paper.toml [plant.arm]) for
  MuJoCo. It moves in the world y-z plane: both hinges turn about +x, so q1 turns +y towards +z,
  as in models/paper_two_link/two_link.urdf. Links 2 m along their own +y, centroids at 1 m,
  10 kg, slender-rod inertia m l^2 / 12 about the centroid normal to the link (a rod has none
  about its own axis; MuJoCo needs a positive value there, and about y nothing turns).
  The tool point is the site "tip". No joint damping, friction or armature: the plant's own
  dynamics are the rigid bodies alone, as in plant-sim. The bridge sets the timestep and the
  RK4 integrator from the scenario; the surface (for contact = "mujoco") is added by the bridge.
-->
<mujoco model="paper_two_link">
  <compiler angle="radian" autolimits="true"/>
  <option gravity="0 0 -9.81" integrator="RK4" timestep="0.0001"/>
  <worldbody>
    <body name="link1">
      <joint name="joint1" type="hinge" axis="1 0 0"/>
      <inertial pos="0 1 0" mass="10" diaginertia="3.3333333333333335 1e-9 3.3333333333333335"/>
      <body name="link2" pos="0 2 0">
        <joint name="joint2" type="hinge" axis="1 0 0"/>
        <inertial pos="0 1 0" mass="10" diaginertia="3.3333333333333335 1e-9 3.3333333333333335"/>
        <site name="tip" pos="0 2 0"/>
      </body>
    </body>
  </worldbody>
</mujoco>
