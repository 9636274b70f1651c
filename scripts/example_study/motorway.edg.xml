<edges>
  <edge id="main" from="A" to="M" numLanes="2" speed="33.33"/>
  <edge id="ramp" from="R" to="M" numLanes="1" speed="22.22"/>
  <edge id="accel" from="M" to="D" numLanes="3" speed="33.33"/>
  <edge id="mid" from="D" to="L" numLanes="2" speed="33.33"/>
  <edge id="drop" from="L" to="B" numLanes="1" speed="33.33"/>
</edges>
