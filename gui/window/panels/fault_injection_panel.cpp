#include "window/panels/fault_injection_panel.hpp"

#include <QGridLayout>
#include <QGroupBox>
#include <QHBoxLayout>
#include <QVBoxLayout>

#include <fmt/format.h>

namespace redlab::gui {

FaultInjectionPanel::FaultInjectionPanel(CommandPort& port, const estimators::Block& block, bool simulated,
                                         QWidget* parent)
    : QWidget(parent), feedback_(port, this) {
  auto* layout = new QVBoxLayout(this);
  mode_ = new QLabel(simulated ? "Simulated rig: the fault is made inside the simulated sensors."
                               : "Software fault on a real rig's readings: RedLab alters the board's readings before "
                                 "the estimators see them; the sensors themselves are not touched.",
                     this);
  mode_->setWordWrap(true);
  mode_->setStyleSheet(simulated ? QString("font-weight: bold;")
                                 : QString("font-weight: bold; color: white; background-color: %1; padding: 4px;")
                                       .arg(kWarningColour));
  layout->addWidget(mode_);

  auto* fault_box = new QGroupBox("Inject a fault", this);
  auto* grid = new QGridLayout(fault_box);
  sensor_ = new QComboBox(fault_box);
  for (int s = 0; s < block.sensor_count(); ++s) sensor_->addItem(QString::fromStdString(block.sensor(s).name), s + 1);
  sensor_->setToolTip("The sensor the fault is put on.");
  kind_ = new QComboBox(fault_box);
  for (std::size_t i = 0; i < kFaultKinds.size(); ++i) {
    kind_->addItem(kFaultKinds[i].word, static_cast<int>(i));
    kind_->setItemData(static_cast<int>(i), kFaultKinds[i].tooltip, Qt::ToolTipRole);
  }
  kind_->setToolTip("What goes wrong with the sensor.");
  value_ = new QDoubleSpinBox(fault_box);
  inject_ = new QPushButton("Inject", fault_box);
  inject_->setToolTip("Put this fault on the sensor from the next sample set (command: fault SENSOR KIND [VALUE]).");
  grid->addWidget(new QLabel("Sensor", fault_box), 0, 0);
  grid->addWidget(sensor_, 0, 1);
  grid->addWidget(new QLabel("Kind", fault_box), 1, 0);
  grid->addWidget(kind_, 1, 1);
  grid->addWidget(new QLabel("Value", fault_box), 2, 0);
  grid->addWidget(value_, 2, 1);
  grid->addWidget(inject_, 3, 1);
  layout->addWidget(fault_box);

  auto* clear_box = new QGroupBox("Clear faults", this);
  auto* clear_row = new QHBoxLayout(clear_box);
  clear_ = new QPushButton("Clear this sensor", clear_box);
  clear_->setToolTip("Remove every fault of the sensor chosen above (command: clear SENSOR).");
  clear_all_ = new QPushButton("Clear all", clear_box);
  clear_all_->setToolTip("Remove every fault of every sensor (command: clear).");
  clear_row->addWidget(clear_);
  clear_row->addWidget(clear_all_);
  layout->addWidget(clear_box);

  auto* noise_box = new QGroupBox("Noise of every channel", this);
  auto* noise_row = new QHBoxLayout(noise_box);
  noise_ = new QDoubleSpinBox(noise_box);
  noise_->setRange(0.0, 1000.0);
  noise_->setDecimals(1);
  noise_->setValue(1.0);
  noise_->setSuffix(" × nominal");
  noise_->setToolTip("The noise of every channel, as a multiple of the sensors' nominal noise (1 = nominal).");
  set_noise_ = new QPushButton("Set noise", noise_box);
  set_noise_->setToolTip("Multiply every channel's noise by this factor (command: noise FACTOR).");
  noise_row->addWidget(noise_);
  noise_row->addWidget(set_noise_);
  layout->addWidget(noise_box);

  layout->addWidget(feedback_.label());
  layout->addStretch(1);

  connect(kind_, QOverload<int>::of(&QComboBox::currentIndexChanged), this, [this](int i) { kind_changed(i); });
  kind_changed(0);
  connect(inject_, &QPushButton::clicked, this, [this] { inject(); });
  connect(clear_, &QPushButton::clicked, this,
          [this] { feedback_.send(fmt::format("clear {}", sensor_->currentData().toInt())); });
  connect(clear_all_, &QPushButton::clicked, this, [this] { feedback_.send("clear"); });
  connect(set_noise_, &QPushButton::clicked, this,
          [this] { feedback_.send("noise " + command_number(noise_->value())); });
}

void FaultInjectionPanel::kind_changed(int index) {
  if (index < 0) return;
  const FaultKindChoice& k = kFaultKinds.at(static_cast<std::size_t>(index));
  const bool takes_value = k.unit != nullptr;
  value_->setEnabled(takes_value);
  if (takes_value) {
    value_->setDecimals(k.decimals);
    value_->setRange(k.min, k.max);
    value_->setSuffix(k.unit);
    value_->setValue(k.initial);
    value_->setToolTip(k.tooltip);
  } else {
    value_->setSuffix("");
    value_->setToolTip(QString(k.tooltip) + " It takes no value.");
  }
  inject_->setToolTip(QString("Put this fault on the sensor from the next sample set: ") + k.tooltip);
}

void FaultInjectionPanel::inject() {
  const FaultKindChoice& k = kFaultKinds.at(static_cast<std::size_t>(kind_->currentIndex()));
  std::string text = fmt::format("fault {} {}", sensor_->currentData().toInt(), k.word);
  if (k.unit != nullptr) text += " " + command_number(value_->value());
  feedback_.send(text);
}

void FaultInjectionPanel::show_frame(const Frame& /*frame*/) { feedback_.poll(); }

}  // namespace redlab::gui
