<?xml version="1.0"?>
<package format="2">
  <name>ijpf_drake</name>
  <version>0.1.0</version>
  <description>Yale Model O hand and the paper's objects for ijpf_drake.</description>
  <maintainer email="ijpf@example.com">ijpf_drake</maintainer>
  <license>BSD-3-Clause</license>
</package>
