<?xml version="1.0"?>
<!-- Drake package manifest for the project's Franka Emika Panda model, so that
     panda.sdf and target.sdf resolve as package://reach_drake_panda/... offline. -->
<package format="2">
  <name>reach_drake_panda</name>
  <version>0.1.0</version>
  <description>Franka Emika Panda (primitive shapes, published kinematics, limits and
    identified inertias) and the target object it presents, for reach_drake.</description>
  <maintainer email="reach_drake@example.invalid">reach_drake</maintainer>
  <license>MIT</license>
</package>
