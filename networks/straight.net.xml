<?xml version="1.0" encoding="UTF-8"?>

<!-- generated on 2026-12-13T09:20:13.015182+00:00 by Eclipse SUMO netconvert 1.28.0
<netconvertConfiguration xmlns:xsi="http://www.w3.org/2001/XMLSchema-instance" xsi:noNamespaceSchemaLocation="http://sumo.dlr.de/xsd/netconvertConfiguration.xsd">

    <input>
        <node-files value="/work/main/networks/tmph7pd17mo/straight.nod.xml"/>
        <edge-files value="/work/main/networks/tmph7pd17mo/straight.edg.xml"/>
    </input>

    <output>
        <precision value="4"/>
        <output-file value="/work/main/networks/tmph7pd17mo/straight.net.xml"/>
    </output>

    <processing>
        <geometry.min-dist value="0.1"/>
        <offset.disable-normalization value="true"/>
    </processing>

    <junctions>
        <no-turnarounds value="true"/>
    </junctions>

    <report>
        <no-warnings value="true"/>
    </report>

</netconvertConfiguration>
-->

<net version="1.20" junctionCornerDetail="5" limitTurnSpeed="5.5000" xmlns:xsi="http://www.w3.org/2001/XMLSchema-instance" xsi:noNamespaceSchemaLocation="http://sumo.dlr.de/xsd/net_file.xsd">

    <location netOffset="0.0000,0.0000" convBoundary="0.0000,0.0000,3000.0000,0.0000" origBoundary="0.0000,0.0000,3000.0000,0.0000" projParameter="!"/>

    <edge id="road" from="start" to="end" priority="-1" spreadType="center">
        <lane id="road_0" index="0" speed="50.0000" length="3000.0000" width="4.0000" shape="0.0000,-2.0000 3000.0000,-2.0000"/>
        <lane id="road_1" index="1" speed="50.0000" length="3000.0000" width="4.0000" shape="0.0000,2.0000 3000.0000,2.0000"/>
    </edge>

    <junction id="end" type="dead_end" x="3000.0000" y="0.0000" incLanes="road_0 road_1" intLanes="" shape="3000.0000,-4.0000 3000.0000,4.0000"/>
    <junction id="start" type="dead_end" x="0.0000" y="0.0000" incLanes="" intLanes="" shape="0.0000,4.0000 0.0000,-4.0000"/>

</net>
