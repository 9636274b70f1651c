<nodes>
    <node id="start" x="0.000000" y="0.000000"/>
    <node id="end" x="-200.000000" y="1000.000000"/>
</nodes>
