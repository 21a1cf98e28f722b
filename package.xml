<?xml version="1.0" encoding="UTF-8" standalone="no" ?>
<package format="1" xmlns="https://wiki.freecad.org/Package_Metadata">
  <name>Img2CAD</name>
  <description>One photo of furniture to an editable parametric FreeCAD model: Bodies, Sketches, Pads, Pockets and named parameters in spreadsheets, with STEP export.</description>
  <version>0.1.0</version>
  <date>2026-12-14</date>
  <maintainer email="maintainers@users.noreply.img2cadfor.example">Img2CAD maintainers</maintainer>
  <license>LGPL-2.1-or-later</license>
  <url type="repository" branch="main">https://github.com/img2cad/img2cad-freecad</url>
  <url type="readme">https://github.com/img2cad/img2cad-freecad/blob/main/README.md</url>
  <icon>freecad_img2cad/resources/icons/img2cad.svg</icon>
  <tag>furniture</tag>
  <tag>image-to-cad</tag>
  <tag>parametric</tag>
  <content>
    <workbench>
      <name>Img2CAD</name>
      <classname>Img2CADWorkbench</classname>
      <description>Import, edit and export Img2CAD programs as PartDesign models.</description>
      <subdirectory>./</subdirectory>
      <icon>freecad_img2cad/resources/icons/img2cad.svg</icon>
      <freecadmin>0.20.0</freecadmin>
      <pythonmin>3.8</pythonmin>
    </workbench>
  </content>
</package>
