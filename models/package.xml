<?xml version="1.0"?>
<!-- Registers this folder as package://reach_drake_models/ for Drake's Parser:
     parser.package_map().AddPackageXml("<repo>/models/package.xml").
     Nothing here is fetched at run time (no package://drake_models). -->
<package format="2">
  <name>reach_drake_models</name>
  <version>0.1.0</version>
  <description>
    SDFormat models of the reach_drake scene: the seated human with a 4-DoF right arm
    (human_arm.sdf), the table (table.sdf) and the sandwich ingredients
    (bread.sdf, mustard.sdf, lettuce.sdf, cheese.sdf: free bodies).
  </description>
  <maintainer email="reach-drake@example.invalid">reach_drake</maintainer>
  <license>MIT</license>
</package>
