<?xml version="1.0" encoding="UTF-8"?>
<!-- Written by uwr_msgs_json.security.policy_xml: edit that, not this file. -->
<policy version="0.2.0">
  <enclaves>
    <enclave path="/uwr/controller">
      <profiles>
        <profile ns="/" node="uwr_controller_node">
          <topics publish="ALLOW">
            <topic>/rosout</topic>
            <topic>/parameter_events</topic>
            <topic>uwr/thruster/command</topic>
            <topic>uwr/controller/status</topic>
            <topic>/diagnostics</topic>
            <topic>~/transition_event</topic>
          </topics>
          <topics subscribe="ALLOW">
            <topic>/clock</topic>
            <topic>/parameter_events</topic>
            <topic>uwr/state</topic>
            <topic>uwr/reference</topic>
          </topics>
          <services reply="ALLOW">
            <service>~/describe_parameters</service>
            <service>~/get_parameter_types</service>
            <service>~/get_parameters</service>
            <service>~/list_parameters</service>
            <service>~/set_parameters</service>
            <service>~/set_parameters_atomically</service>
            <service>~/get_type_description</service>
            <service>~/change_state</service>
            <service>~/get_available_states</service>
            <service>~/get_available_transitions</service>
            <service>~/get_state</service>
            <service>~/get_transition_graph</service>
          </services>
        </profile>
        <profile ns="/" node="uwr_controller_node_estop">
          <topics publish="ALLOW">
            <topic>/rosout</topic>
            <topic>/parameter_events</topic>
            <topic>/diagnostics</topic>
          </topics>
          <topics subscribe="ALLOW">
            <topic>/clock</topic>
            <topic>/parameter_events</topic>
            <topic>uwr/estop</topic>
          </topics>
        </profile>
      </profiles>
    </enclave>
    <enclave path="/uwr/sim">
      <profiles>
        <profile ns="/" node="uwr_sim_node">
          <topics publish="ALLOW">
            <topic>/rosout</topic>
            <topic>/parameter_events</topic>
            <topic>uwr/state</topic>
            <topic>uwr/thruster/state</topic>
            <topic>uwr/thruster/thrust</topic>
            <topic>/clock</topic>
            <topic>/diagnostics</topic>
          </topics>
          <topics subscribe="ALLOW">
            <topic>/clock</topic>
            <topic>/parameter_events</topic>
            <topic>uwr/thruster/command</topic>
          </topics>
          <services reply="ALLOW">
            <service>~/describe_parameters</service>
            <service>~/get_parameter_types</service>
            <service>~/get_parameters</service>
            <service>~/list_parameters</service>
            <service>~/set_parameters</service>
            <service>~/set_parameters_atomically</service>
            <service>~/get_type_description</service>
          </services>
        </profile>
        <profile ns="/" node="uwr_sim_node_estop">
          <topics publish="ALLOW">
            <topic>/rosout</topic>
            <topic>/parameter_events</topic>
            <topic>/diagnostics</topic>
          </topics>
          <topics subscribe="ALLOW">
            <topic>/clock</topic>
            <topic>/parameter_events</topic>
            <topic>uwr/estop</topic>
          </topics>
        </profile>
      </profiles>
    </enclave>
    <enclave path="/uwr/bridge">
      <profiles>
        <profile ns="/" node="uwr_station_bridge">
          <topics publish="ALLOW">
            <topic>/rosout</topic>
            <topic>/parameter_events</topic>
            <topic>uwr/state</topic>
            <topic>uwr/thruster/state</topic>
            <topic>uwr/thruster/thrust</topic>
            <topic>/clock</topic>
            <topic>/diagnostics</topic>
            <topic>~/transition_event</topic>
          </topics>
          <topics subscribe="ALLOW">
            <topic>/clock</topic>
            <topic>/parameter_events</topic>
            <topic>uwr/thruster/command</topic>
          </topics>
          <services reply="ALLOW">
            <service>~/describe_parameters</service>
            <service>~/get_parameter_types</service>
            <service>~/get_parameters</service>
            <service>~/list_parameters</service>
            <service>~/set_parameters</service>
            <service>~/set_parameters_atomically</service>
            <service>~/get_type_description</service>
            <service>~/change_state</service>
            <service>~/get_available_states</service>
            <service>~/get_available_transitions</service>
            <service>~/get_state</service>
            <service>~/get_transition_graph</service>
          </services>
        </profile>
        <profile ns="/" node="uwr_station_bridge_estop">
          <topics publish="ALLOW">
            <topic>/rosout</topic>
            <topic>/parameter_events</topic>
            <topic>/diagnostics</topic>
          </topics>
          <topics subscribe="ALLOW">
            <topic>/clock</topic>
            <topic>/parameter_events</topic>
            <topic>uwr/estop</topic>
          </topics>
        </profile>
      </profiles>
    </enclave>
    <enclave path="/uwr/trajectory">
      <profiles>
        <profile ns="/" node="uwr_trajectory_node">
          <topics publish="ALLOW">
            <topic>/rosout</topic>
            <topic>/parameter_events</topic>
            <topic>uwr/reference</topic>
            <topic>/diagnostics</topic>
          </topics>
          <topics subscribe="ALLOW">
            <topic>/clock</topic>
            <topic>/parameter_events</topic>
          </topics>
          <services reply="ALLOW">
            <service>~/describe_parameters</service>
            <service>~/get_parameter_types</service>
            <service>~/get_parameters</service>
            <service>~/list_parameters</service>
            <service>~/set_parameters</service>
            <service>~/set_parameters_atomically</service>
            <service>~/get_type_description</service>
          </services>
        </profile>
      </profiles>
    </enclave>
    <enclave path="/uwr/recorder">
      <profiles>
        <profile ns="/" node="uwr_recorder">
          <topics publish="ALLOW">
            <topic>/rosout</topic>
            <topic>/parameter_events</topic>
            <topic>/diagnostics</topic>
          </topics>
          <topics subscribe="ALLOW">
            <topic>/clock</topic>
            <topic>/parameter_events</topic>
            <topic>uwr/state</topic>
            <topic>uwr/thruster/state</topic>
            <topic>uwr/thruster/thrust</topic>
            <topic>uwr/reference</topic>
            <topic>uwr/thruster/command</topic>
            <topic>uwr/controller/status</topic>
            <topic>/diagnostics</topic>
            <topic>/clock</topic>
            <topic>uwr/estop</topic>
          </topics>
          <services reply="ALLOW">
            <service>~/describe_parameters</service>
            <service>~/get_parameter_types</service>
            <service>~/get_parameters</service>
            <service>~/list_parameters</service>
            <service>~/set_parameters</service>
            <service>~/set_parameters_atomically</service>
            <service>~/get_type_description</service>
          </services>
        </profile>
      </profiles>
    </enclave>
    <enclave path="/uwr/foxglove">
      <profiles>
        <profile ns="/" node="uwr_foxglove">
          <topics publish="ALLOW">
            <topic>/rosout</topic>
            <topic>/parameter_events</topic>
            <topic>/diagnostics</topic>
          </topics>
          <topics subscribe="ALLOW">
            <topic>/clock</topic>
            <topic>/parameter_events</topic>
            <topic>uwr/state</topic>
            <topic>uwr/thruster/state</topic>
            <topic>uwr/thruster/thrust</topic>
            <topic>uwr/reference</topic>
            <topic>uwr/thruster/command</topic>
            <topic>uwr/controller/status</topic>
            <topic>/diagnostics</topic>
            <topic>/clock</topic>
            <topic>uwr/estop</topic>
          </topics>
          <services reply="ALLOW">
            <service>~/describe_parameters</service>
            <service>~/get_parameter_types</service>
            <service>~/get_parameters</service>
            <service>~/list_parameters</service>
            <service>~/set_parameters</service>
            <service>~/set_parameters_atomically</service>
            <service>~/get_type_description</service>
          </services>
          <services request="ALLOW">
            <service>/uwr_controller_node/get_parameters</service>
            <service>/uwr_controller_node/set_parameters</service>
          </services>
        </profile>
      </profiles>
    </enclave>
    <enclave path="/uwr/operator">
      <profiles>
        <profile ns="/" node="uwr_estop">
          <topics publish="ALLOW">
            <topic>/rosout</topic>
            <topic>/parameter_events</topic>
            <topic>uwr/estop</topic>
          </topics>
          <topics subscribe="ALLOW">
            <topic>/clock</topic>
            <topic>/parameter_events</topic>
            <topic>uwr/state</topic>
            <topic>uwr/thruster/state</topic>
            <topic>uwr/thruster/thrust</topic>
            <topic>uwr/reference</topic>
            <topic>uwr/thruster/command</topic>
            <topic>uwr/controller/status</topic>
            <topic>/diagnostics</topic>
            <topic>/clock</topic>
            <topic>uwr/estop</topic>
            <topic>/rosout</topic>
          </topics>
          <services reply="ALLOW">
            <service>~/describe_parameters</service>
            <service>~/get_parameter_types</service>
            <service>~/get_parameters</service>
            <service>~/list_parameters</service>
            <service>~/set_parameters</service>
            <service>~/set_parameters_atomically</service>
            <service>~/get_type_description</service>
          </services>
          <services request="ALLOW">
            <service>/uwr_controller_node/change_state</service>
            <service>/uwr_controller_node/get_available_states</service>
            <service>/uwr_controller_node/get_available_transitions</service>
            <service>/uwr_controller_node/get_state</service>
            <service>/uwr_controller_node/get_transition_graph</service>
            <service>/uwr_controller_node/describe_parameters</service>
            <service>/uwr_controller_node/get_parameter_types</service>
            <service>/uwr_controller_node/get_parameters</service>
            <service>/uwr_controller_node/list_parameters</service>
            <service>/uwr_controller_node/set_parameters</service>
            <service>/uwr_controller_node/set_parameters_atomically</service>
            <service>/uwr_controller_node/get_type_description</service>
            <service>/uwr_station_bridge/change_state</service>
            <service>/uwr_station_bridge/get_available_states</service>
            <service>/uwr_station_bridge/get_available_transitions</service>
            <service>/uwr_station_bridge/get_state</service>
            <service>/uwr_station_bridge/get_transition_graph</service>
            <service>/uwr_station_bridge/describe_parameters</service>
            <service>/uwr_station_bridge/get_parameter_types</service>
            <service>/uwr_station_bridge/get_parameters</service>
            <service>/uwr_station_bridge/list_parameters</service>
            <service>/uwr_station_bridge/set_parameters</service>
            <service>/uwr_station_bridge/set_parameters_atomically</service>
            <service>/uwr_station_bridge/get_type_description</service>
          </services>
        </profile>
        <profile ns="/" node="uwr_lifecycle">
          <topics publish="ALLOW">
            <topic>/rosout</topic>
            <topic>/parameter_events</topic>
            <topic>uwr/estop</topic>
          </topics>
          <topics subscribe="ALLOW">
            <topic>/clock</topic>
            <topic>/parameter_events</topic>
            <topic>uwr/state</topic>
            <topic>uwr/thruster/state</topic>
            <topic>uwr/thruster/thrust</topic>
            <topic>uwr/reference</topic>
            <topic>uwr/thruster/command</topic>
            <topic>uwr/controller/status</topic>
            <topic>/diagnostics</topic>
            <topic>/clock</topic>
            <topic>uwr/estop</topic>
            <topic>/rosout</topic>
          </topics>
          <services reply="ALLOW">
            <service>~/describe_parameters</service>
            <service>~/get_parameter_types</service>
            <service>~/get_parameters</service>
            <service>~/list_parameters</service>
            <service>~/set_parameters</service>
            <service>~/set_parameters_atomically</service>
            <service>~/get_type_description</service>
          </services>
          <services request="ALLOW">
            <service>/uwr_controller_node/change_state</service>
            <service>/uwr_controller_node/get_available_states</service>
            <service>/uwr_controller_node/get_available_transitions</service>
            <service>/uwr_controller_node/get_state</service>
            <service>/uwr_controller_node/get_transition_graph</service>
            <service>/uwr_controller_node/describe_parameters</service>
            <service>/uwr_controller_node/get_parameter_types</service>
            <service>/uwr_controller_node/get_parameters</service>
            <service>/uwr_controller_node/list_parameters</service>
            <service>/uwr_controller_node/set_parameters</service>
            <service>/uwr_controller_node/set_parameters_atomically</service>
            <service>/uwr_controller_node/get_type_description</service>
            <service>/uwr_station_bridge/change_state</service>
            <service>/uwr_station_bridge/get_available_states</service>
            <service>/uwr_station_bridge/get_available_transitions</service>
            <service>/uwr_station_bridge/get_state</service>
            <service>/uwr_station_bridge/get_transition_graph</service>
            <service>/uwr_station_bridge/describe_parameters</service>
            <service>/uwr_station_bridge/get_parameter_types</service>
            <service>/uwr_station_bridge/get_parameters</service>
            <service>/uwr_station_bridge/list_parameters</service>
            <service>/uwr_station_bridge/set_parameters</service>
            <service>/uwr_station_bridge/set_parameters_atomically</service>
            <service>/uwr_station_bridge/get_type_description</service>
          </services>
        </profile>
        <profile ns="/" node="uwr_closed_loop_monitor">
          <topics publish="ALLOW">
            <topic>/rosout</topic>
            <topic>/parameter_events</topic>
            <topic>uwr/estop</topic>
          </topics>
          <topics subscribe="ALLOW">
            <topic>/clock</topic>
            <topic>/parameter_events</topic>
            <topic>uwr/state</topic>
            <topic>uwr/thruster/state</topic>
            <topic>uwr/thruster/thrust</topic>
            <topic>uwr/reference</topic>
            <topic>uwr/thruster/command</topic>
            <topic>uwr/controller/status</topic>
            <topic>/diagnostics</topic>
            <topic>/clock</topic>
            <topic>uwr/estop</topic>
            <topic>/rosout</topic>
          </topics>
          <services reply="ALLOW">
            <service>~/describe_parameters</service>
            <service>~/get_parameter_types</service>
            <service>~/get_parameters</service>
            <service>~/list_parameters</service>
            <service>~/set_parameters</service>
            <service>~/set_parameters_atomically</service>
            <service>~/get_type_description</service>
          </services>
          <services request="ALLOW">
            <service>/uwr_controller_node/change_state</service>
            <service>/uwr_controller_node/get_available_states</service>
            <service>/uwr_controller_node/get_available_transitions</service>
            <service>/uwr_controller_node/get_state</service>
            <service>/uwr_controller_node/get_transition_graph</service>
            <service>/uwr_controller_node/describe_parameters</service>
            <service>/uwr_controller_node/get_parameter_types</service>
            <service>/uwr_controller_node/get_parameters</service>
            <service>/uwr_controller_node/list_parameters</service>
            <service>/uwr_controller_node/set_parameters</service>
            <service>/uwr_controller_node/set_parameters_atomically</service>
            <service>/uwr_controller_node/get_type_description</service>
            <service>/uwr_station_bridge/change_state</service>
            <service>/uwr_station_bridge/get_available_states</service>
            <service>/uwr_station_bridge/get_available_transitions</service>
            <service>/uwr_station_bridge/get_state</service>
            <service>/uwr_station_bridge/get_transition_graph</service>
            <service>/uwr_station_bridge/describe_parameters</service>
            <service>/uwr_station_bridge/get_parameter_types</service>
            <service>/uwr_station_bridge/get_parameters</service>
            <service>/uwr_station_bridge/list_parameters</service>
            <service>/uwr_station_bridge/set_parameters</service>
            <service>/uwr_station_bridge/set_parameters_atomically</service>
            <service>/uwr_station_bridge/get_type_description</service>
          </services>
        </profile>
      </profiles>
    </enclave>
  </enclaves>
</policy>
