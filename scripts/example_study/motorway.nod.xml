<!-- A motorway section: an on-ramp merge at M (its acceleration lane ends at D) and a lane drop
     at L (two lanes to one). -->
<nodes>
  <node id="A" x="0" y="0"/>
  <node id="R" x="250" y="-80"/>
  <node id="M" x="600" y="0" type="priority"/>
  <node id="D" x="850" y="0" type="priority"/>
  <node id="L" x="1400" y="0" type="priority"/>
  <node id="B" x="1900" y="0"/>
</nodes>
