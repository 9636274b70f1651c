<!-- Cars and trucks drawn from one vType distribution; random (Bernoulli) departures. -->
<routes>
  <vTypeDistribution id="mix">
    <vType id="car" vClass="passenger" length="4.5" maxSpeed="36" speedFactor="normc(1,0.1,0.8,1.2)" probability="0.85"/>
    <vType id="truck" vClass="truck" length="12" maxSpeed="25" accel="1.0" decel="4.0" probability="0.15"/>
  </vTypeDistribution>
  <flow id="main" type="mix" begin="0" end="300" probability="0.3" from="main" to="drop"
        departLane="random" departSpeed="desired"/>
  <flow id="ramp" type="mix" begin="0" end="300" probability="0.08" from="ramp" to="drop"
        departLane="best" departSpeed="desired"/>
</routes>
