// The component lifecycle (rig/component.hpp): every transition, the one convention for "already
// there", wrong states, failures, faults while active, and recovery; then the real components'
// error states: a table that cannot be reached, a board device that does not exist, a simulated
// rig that stopped.
#include <netinet/in.h>
#include <sys/socket.h>
#include <unistd.h>

#include <gtest/gtest.h>

#include "redlab/rig/component.hpp"
#include "redlab/rig/live_pipeline.hpp"
#include "redlab/rig/sensor_link.hpp"
#include "redlab/rig/sim_component.hpp"
#include "redlab/rig/table_link.hpp"
#include "redlab/rig/table_server.hpp"
#include "closed_port.hpp"

namespace redlab::rig {
namespace {

class FakeComponent final : public Component {
 public:
  FakeComponent() : Component("fake part") {}
  [[nodiscard]] RecoveryPolicy recovery() const noexcept override { return {std::nullopt, "by hand"}; }
  bool fail_configure{false};
  bool fail_activate{false};
  bool throw_on_configure{false};
  std::optional<std::string> fault;
  int configured{0}, activated{0}, deactivated{0}, cleaned{0};

 private:
  Transition on_configure() override {
    if (throw_on_configure) throw std::invalid_argument("bad value 7");
    ++configured;
    return fail_configure ? Transition::failure("fake part: the setting is wrong; change it") : Transition::success();
  }
  Transition on_activate() override {
    ++activated;
    return fail_activate ? Transition::failure("fake part: device busy; unplug it") : Transition::success();
  }
  void on_deactivate() noexcept override { ++deactivated; }
  void on_cleanup() noexcept override { ++cleaned; }
  std::optional<std::string> on_check_health() override { return fault; }
};

TEST(Component, GoesUpAndDownThroughEachStateOnce) {
  FakeComponent c;
  EXPECT_EQ(c.state(), ComponentState::kUnconfigured);
  EXPECT_TRUE(c.configure().ok());
  EXPECT_EQ(c.state(), ComponentState::kInactive);
  EXPECT_TRUE(c.activate().ok());
  EXPECT_EQ(c.state(), ComponentState::kActive);
  EXPECT_TRUE(c.deactivate().ok());
  EXPECT_EQ(c.state(), ComponentState::kInactive);
  EXPECT_TRUE(c.cleanup().ok());
  EXPECT_EQ(c.state(), ComponentState::kUnconfigured);
  EXPECT_EQ(c.configured, 1);
  EXPECT_EQ(c.activated, 1);
  EXPECT_EQ(c.deactivated, 1);
  EXPECT_EQ(c.cleaned, 1);
}

TEST(Component, AskingForTheStateItIsInIsOkAndDoesNothing) {
  FakeComponent c;
  ASSERT_TRUE(c.configure().ok());
  EXPECT_EQ(c.configure().result, TransitionResult::kOk);
  ASSERT_TRUE(c.activate().ok());
  EXPECT_EQ(c.activate().result, TransitionResult::kOk) << "already started is not an error";
  EXPECT_EQ(c.configured, 1);
  EXPECT_EQ(c.activated, 1);
  ASSERT_TRUE(c.deactivate().ok());
  EXPECT_TRUE(c.deactivate().ok());
  EXPECT_EQ(c.deactivated, 1);
}

TEST(Component, ATransitionFromTheWrongStateIsRefusedAndChangesNothing) {
  FakeComponent c;
  const Transition t = c.activate();
  EXPECT_EQ(t.result, TransitionResult::kWrongState);
  EXPECT_NE(t.message.find("fake part"), std::string::npos) << t.message;
  EXPECT_NE(t.message.find("configure it first"), std::string::npos) << t.message;
  EXPECT_EQ(c.state(), ComponentState::kUnconfigured);
  EXPECT_EQ(c.activated, 0);
  ASSERT_TRUE(c.configure().ok());
  ASSERT_TRUE(c.activate().ok());
  EXPECT_EQ(c.cleanup().result, TransitionResult::kWrongState);
  EXPECT_EQ(c.state(), ComponentState::kActive);
  EXPECT_EQ(c.recover().result, TransitionResult::kWrongState) << "only a component in error is recovered";
}

TEST(Component, AFailedActivationEntersErrorWithItsMessageAndRecovers) {
  FakeComponent c;
  c.fail_activate = true;
  ASSERT_TRUE(c.configure().ok());
  const Transition t = c.activate();
  EXPECT_EQ(t.result, TransitionResult::kFailed);
  EXPECT_EQ(c.state(), ComponentState::kError);
  EXPECT_EQ(c.error(), "fake part: device busy; unplug it");
  EXPECT_EQ(c.deactivated, 1) << "whatever the failed activation started is stopped";
  EXPECT_EQ(c.configure().result, TransitionResult::kWrongState);
  EXPECT_EQ(c.activate().result, TransitionResult::kWrongState);
  ASSERT_TRUE(c.recover().ok());
  EXPECT_EQ(c.state(), ComponentState::kUnconfigured);
  EXPECT_EQ(c.cleaned, 1);
  c.fail_activate = false;
  EXPECT_TRUE(c.configure().ok());
  EXPECT_TRUE(c.activate().ok());
  EXPECT_EQ(c.state(), ComponentState::kActive);
}

TEST(Component, AFailedOrThrowingConfigurationEntersError) {
  FakeComponent c;
  c.fail_configure = true;
  EXPECT_EQ(c.configure().result, TransitionResult::kFailed);
  EXPECT_EQ(c.state(), ComponentState::kError);
  ASSERT_TRUE(c.recover().ok());
  c.fail_configure = false;
  c.throw_on_configure = true;
  const Transition t = c.configure();
  EXPECT_EQ(t.result, TransitionResult::kFailed);
  EXPECT_EQ(t.message, "fake part: bad value 7");
  EXPECT_EQ(c.state(), ComponentState::kError);
}

TEST(Component, AFaultWhileActiveIsFoundByTheHealthCheck) {
  FakeComponent c;
  ASSERT_TRUE(c.configure().ok());
  ASSERT_TRUE(c.activate().ok());
  EXPECT_FALSE(c.check_health());
  c.fault = "fake part: the cable came out; plug it back in";
  EXPECT_TRUE(c.check_health());
  EXPECT_EQ(c.state(), ComponentState::kError);
  EXPECT_EQ(c.error(), *c.fault);
  EXPECT_EQ(c.deactivated, 1);
  EXPECT_FALSE(c.check_health()) << "reported once";
}

using test::closed_port;

TEST(TableLinkComponent, ATableThatCannotBeReachedFailsActivationNamingItAndRecoversOnceItAnswers) {
  const std::uint16_t port = closed_port();
  TableLinkConfig config;
  config.controller.link.endpoint = daq::ModbusTcpEndpoint{"127.0.0.1", port};
  config.controller.link.connect_timeout = std::chrono::milliseconds(300);
  std::vector<TableOutcome> outcomes;
  std::mutex m;
  config.on_outcome = [&](TableOutcome o) {
    const std::lock_guard<std::mutex> lock(m);
    outcomes.push_back(std::move(o));
  };
  TableLink link(config);
  ASSERT_TRUE(link.configure().ok());
  const Transition t = link.activate();
  EXPECT_EQ(t.result, TransitionResult::kFailed);
  EXPECT_EQ(link.state(), ComponentState::kError);
  EXPECT_NE(link.error().find("127.0.0.1:" + std::to_string(port)), std::string::npos) << link.error();
  ASSERT_TRUE(link.recovery().automatic_retry.has_value());

  link.request(TableRequest{TableRequest::Kind::kHome, {}, std::nullopt, "home", 7});
  {
    const std::lock_guard<std::mutex> lock(m);
    ASSERT_EQ(outcomes.size(), 1U);
    EXPECT_EQ(outcomes[0].command_id, 7U);
    EXPECT_EQ(outcomes[0].kind, TableOutcomeKind::kRefused);
    EXPECT_NE(outcomes[0].text.find("error"), std::string::npos) << outcomes[0].text;
  }

  TableServerConfig sc;
  sc.tcp_port = port;
  sc.model.start_homed = true;
  TableServer server(sc);
  server.start();
  ASSERT_TRUE(link.recover().ok());
  ASSERT_TRUE(link.configure().ok());
  EXPECT_TRUE(link.activate().ok()) << link.error();
  EXPECT_EQ(link.state(), ComponentState::kActive);
  EXPECT_TRUE(link.deactivate().ok());
}

TEST(SensorLinkComponent, ABoardDeviceThatDoesNotExistFailsActivationNamingIt) {
  const estimators::Block block = estimators::make_preset("n4-octa");
  const std::vector<SensorModel> models(4, SensorModel::kAdxl203);
  LivePipeline::Config pc(block, nominal_conversions(block, models), nominal_channel_noise(block, models));
  SensorLink link(pc, [] {
    daq::SerialConfig s;
    s.path = "/dev/redlab-no-such-board";
    return std::make_unique<SerialSampleSource>(s);
  });
  ASSERT_TRUE(link.configure().ok()) << link.error();
  EXPECT_EQ(link.activate().result, TransitionResult::kFailed);
  EXPECT_EQ(link.state(), ComponentState::kError);
  EXPECT_NE(link.error().find("/dev/redlab-no-such-board"), std::string::npos) << link.error();
  EXPECT_FALSE(link.recovery().automatic_retry.has_value()) << "a source error needs the user";
  EXPECT_TRUE(link.recover().ok());
  EXPECT_EQ(link.pipeline(), nullptr);
}

TEST(SimRigComponent, ARigThatStoppedIsInErrorAfterTheHealthCheck) {
  SimRigConfig sc;
  sc.modbus_port = 0;
  sc.rate_Hz = 100.0;
  SimRigInProcess sim(sc);
  ASSERT_TRUE(sim.configure().ok()) << sim.error();
  ASSERT_TRUE(sim.activate().ok()) << sim.error();
  EXPECT_FALSE(sim.endpoints().serial_device.empty());
  EXPECT_NE(sim.endpoints().modbus_port, 0);
  EXPECT_FALSE(sim.check_health());
  sim.rig()->stop();
  EXPECT_TRUE(sim.check_health());
  EXPECT_EQ(sim.state(), ComponentState::kError);
  EXPECT_EQ(sim.error(), "the simulated rig stopped");
  EXPECT_TRUE(sim.recover().ok());
}

}  // namespace
}  // namespace redlab::rig
