<?xml version="1.0" encoding="UTF-8"?>
<!-- The MIME type of a triplet-at project file (docs/project-file.md), for the freedesktop
     shared-mime-info database: xdg-mime install triplet-at-mime.xml -->
<mime-info xmlns="http://www.freedesktop.org/standards/shared-mime-info">
  <mime-type type="application/x-triplet-at-project">
    <comment>triplet-at project</comment>
    <sub-class-of type="application/json"/>
    <generic-icon name="x-office-document"/>
    <glob pattern="*.tat"/>
    <magic priority="50">
      <match type="string" value="&quot;format&quot;: &quot;triplet-at project&quot;" offset="0:64"/>
    </magic>
  </mime-type>
</mime-info>
