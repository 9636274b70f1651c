<?xml version="1.0" encoding="UTF-8"?>

<!-- generated on 2026-12-13T09:02:27.212787+00:00 by Eclipse SUMO netconvert 1.28.0
<netconvertConfiguration xmlns:xsi="http://www.w3.org/2001/XMLSchema-instance" xsi:noNamespaceSchemaLocation="http://sumo.dlr.de/xsd/netconvertConfiguration.xsd">

    <input>
        <node-files value="/work/main/networks/tmplq714djj/straight.nod.xml"/>
        <edge-files value="/work/main/networks/tmplq714djj/straight.edg.xml"/>
    </input>

    <output>
        <output-file value="/work/main/networks/tmplq714djj/straight.net.xml"/>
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

<net version="1.20" junctionCornerDetail="5" limitTurnSpeed="5.50" xmlns:xsi="http://www.w3.org/2001/XMLSchema-instance" xsi:noNamespaceSchemaLocation="http://sumo.dlr.de/xsd/net_file.xsd">

    <location netOffset="0.00,0.00" convBoundary="0.00,0.00,3000.00,0.00" origBoundary="0.00,0.00,3000.00,0.00" projParameter="!"/>

    <edge id="road" from="start" to="end" priority="-1" spreadType="center">
        <lane id="road_0" index="0" speed="50.00" length="3000.00" width="4.00" shape="0.00,-2.00 3000.00,-2.00"/>
        <lane id="road_1" index="1" speed="50.00" length="3000.00" width="4.00" shape="0.00,2.00 3000.00,2.00"/>
    </edge>

    <junction id="end" type="dead_end" x="3000.00" y="0.00" incLanes="road_0 road_1" intLanes="" shape="3000.00,-4.00 3000.00,4.00"/>
    <junction id="start" type="dead_end" x="0.00" y="0.00" incLanes="" intLanes="" shape="0.00,4.00 0.00,-4.00"/>

</net>
