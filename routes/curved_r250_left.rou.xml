<routes>
    <vType id="car" length="4.5" width="1.8" sigma="0"/>
    <route id="main" edges="road"/>
    <!-- the paper's section 5.1 start: a leader at 36 km/h 65 m ahead of an ego at 72 km/h -->
    <vehicle id="lead" type="car" route="main" depart="0" departLane="1" departPos="89.5"
             departSpeed="10" insertionChecks="none"/>
    <vehicle id="ego" type="car" route="main" depart="0" departLane="1" departPos="20"
             departSpeed="20" insertionChecks="none"/>
</routes>
