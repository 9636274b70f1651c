<!-- accel_0 (the acceleration lane) and mid_0 (the dropped lane) lead nowhere: their traffic
     must change lanes to go on. -->
<connections>
  <connection from="main" to="accel" fromLane="0" toLane="1"/>
  <connection from="main" to="accel" fromLane="1" toLane="2"/>
  <connection from="ramp" to="accel" fromLane="0" toLane="0"/>
  <connection from="accel" to="mid" fromLane="1" toLane="0"/>
  <connection from="accel" to="mid" fromLane="2" toLane="1"/>
  <connection from="mid" to="drop" fromLane="1" toLane="0"/>
</connections>
