<nodes>
    <node id="start" x="0.000000" y="0.000000"/>
    <node id="end" x="-300.000000" y="-500.000000"/>
</nodes>
