<edges>
    <edge id="road" from="start" to="end" numLanes="2" width="4" speed="50" spreadType="center"
          shape="0.000000,0.000000 3000.000000,0.000000"/>
</edges>
