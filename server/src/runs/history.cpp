#include "history.hpp"

#include <mutex>
#include <utility>

#include "fanout.hpp"
#include "wire.hpp"

namespace biped::server {
namespace {

bool part_of_the_past(EventType t) {
  return t == EventType::kTouchdown || t == EventType::kLiftoff || t == EventType::kStepComplete ||
         t == EventType::kApex || t == EventType::kScuff || t == EventType::kParamChange ||
         t == EventType::kSlipStart || t == EventType::kSlipEnd || t == EventType::kPushRecovered;
}

class HistoryJob : public std::enable_shared_from_this<HistoryJob> {
 public:
  HistoryJob(HistoryPlan plan, Downloads& downloads) : plan_(std::move(plan)), downloads_(downloads) {}

  void post() {
    downloads_.post_task([self = shared_from_this()] { self->turn(); });
  }

 private:
  // A frame (body set) or an event of the past, in order.
  struct Item {
    std::shared_ptr<const std::string> body;
    std::uint32_t seq = 0;
    v1::Event event;
    long tick = -1;  // a frame's
  };

  // One turn on a download thread: replays and hands over while the reader has room.
  void turn() {
    auto run = plan_.run.lock();
    if (!run) return;
    if (!replay_ && !begin(*run)) return;
    for (;;) {
      downloads_.check_not_stopping();
      const long room = plan_.credit->window() - plan_.credit->outstanding();
      if (room <= 0) {
        plan_.credit->wake_when_room([self = shared_from_this()] { self->post(); });
        return;
      }
      produce(static_cast<std::size_t>(room));
      std::lock_guard lock(run->mu);
      if (!hand_over(*run)) return;
    }
  }

  // Copies what defines the run's past (the run's lock taken here). False when there is
  // nothing to do.
  bool begin(LiveRun& r) {
    RunSpec spec;
    std::vector<LiveChange> changes;
    {
      std::lock_guard lock(r.mu);
      if (r.deleted || r.fanout.find(plan_.subscription) == nullptr) return false;
      if (!plan_.start) {
        spec = r.spec();
        changes = r.driver->changes();
        // a change at the run's tick now is applied as a live one: a logged change's event comes
        // with the tick after it, which the replay may never take
        while (!changes.empty() && changes.back().tick >= r.tick()) {
          later_.insert(later_.begin(), changes.back());
          changes.pop_back();
        }
      } else {
        // the checkpoint holds the changes before it; the later ones are applied at their ticks
        const std::vector<LiveChange>& all = r.driver->changes();
        later_.assign(all.begin() + static_cast<long>(plan_.start->changes().size()), all.end());
      }
      known_changes_ = r.driver->changes().size();
      generation_ = r.generation;
      target_ = r.tick();
      run_id_ = r.id;
    }
    if (plan_.start) {
      replay_ = std::make_unique<biped::Run>(*plan_.start);
      plan_.start.reset();
    } else {
      replay_ = std::make_unique<biped::Run>(plan_.model, std::move(spec), std::move(changes),
                                             RunOptions{.keep_steps = false});
    }
    if (replay_->tick_index() >= plan_.from_tick && replay_->tick_index() % plan_.every == 0) add_frame();
    return true;
  }

  void add_frame() {
    const long tick = replay_->tick_index();
    batch_.push_back({Fanout::encode_body(run_id_, replay_->frame(), plan_.encoding),
                      static_cast<std::uint32_t>(tick / plan_.every), {}, tick});
  }

  // Replays up to the run's tick as last seen, until `room` items are ready.
  void produce(std::size_t room) {
    long since_check = 0;
    while (batch_.size() < room && replay_->tick_index() < target_ && !replay_->done()) {
      apply_due_changes();
      replay_->tick();
      const long tick = replay_->tick_index();
      if (tick < plan_.from_tick) {
        if (++since_check == 100000) {
          since_check = 0;
          downloads_.check_not_stopping();
        }
        continue;
      }
      collect();
      if (tick % plan_.every == 0) add_frame();
    }
  }

  // The changes the run made live after the copy that are due now, and their events (the run
  // driver applies the copied ones itself).
  void apply_due_changes() {
    while (next_later_ < later_.size() && later_[next_later_].tick == replay_->tick_index()) {
      const LiveChange& c = later_[next_later_++];
      replay_->change({{c.key, c.is_text, c.text, c.number}});
      collect();
    }
  }

  // The step and change events the replay's last tick (or change) made.
  void collect() {
    if (replay_->tick_index() < plan_.from_tick) return;
    for (const Event& e : replay_->events()) {
      if (!part_of_the_past(e.type)) continue;
      Item item;
      to_proto(e, item.event);
      item.event.set_run_id(run_id_);
      batch_.push_back(std::move(item));
    }
  }

  void send(StreamSink& sink, Item& item) {
    plan_.credit->take();
    if (item.body) last_frame_tick_ = item.tick;
    if (item.body) {
      sink.push_frame(plan_.subscription, std::move(item.body), item.seq, true);
    } else {
      sink.push_event(plan_.subscription, item.event, true);
    }
  }

  // With the run's lock: hands the batch over, learns the run's later changes and where it is,
  // and joins once the replay has reached it. False when the job is over.
  bool hand_over(LiveRun& r) {
    auto sink = plan_.sink.lock();
    if (!sink || r.deleted || r.fanout.find(plan_.subscription) == nullptr) return false;
    if (r.generation != generation_) {
      // reset meanwhile: this past is no longer the run's
      batch_.clear();
      finish(r, *sink, "the run was reset: live from its new start");
      return false;
    }
    for (Item& item : batch_) send(*sink, item);
    batch_.clear();
    const std::vector<LiveChange>& all = r.driver->changes();
    for (; known_changes_ < all.size(); ++known_changes_) later_.push_back(all[known_changes_]);
    target_ = r.tick();
    if (replay_->tick_index() < target_ && !replay_->done()) return true;
    // caught up: a change the run made at this very tick is the past's last word
    apply_due_changes();
    for (Item& item : batch_) send(*sink, item);
    batch_.clear();
    finish(r, *sink, "");
    return false;
  }

  void finish(LiveRun& r, StreamSink& sink, const std::string& reason) {
    const long tick = replay_->tick_index();
    // a run that ended off this subscription's grid: its last state too, as the next seq
    if (reason.empty() && ended(r.status) && tick % plan_.every != 0) {
      Item last{Fanout::encode_body(run_id_, replay_->frame(), plan_.encoding),
                static_cast<std::uint32_t>((tick + plan_.every - 1) / plan_.every), {}, tick};
      send(sink, last);
    }
    Item end;
    end.event.set_type(v1::EVENT_TYPE_HISTORY_END);
    end.event.set_run_id(run_id_);
    end.event.set_sim_time(replay_->sim().state().t);
    end.event.set_reason(reason);
    send(sink, end);
    // the live stream knows which frame was the last (a stop sends none it has had)
    if (Subscriber* s = r.fanout.find(plan_.subscription)) s->last_frame_tick = last_frame_tick_;
    r.fanout.join(plan_.subscription);
    if (plan_.joined) plan_.joined(r);
  }

  HistoryPlan plan_;
  Downloads& downloads_;
  std::string run_id_;
  std::unique_ptr<biped::Run> replay_;
  std::uint64_t generation_ = 0;
  std::size_t known_changes_ = 0;   // of the run's change log, copied or in later_
  std::vector<LiveChange> later_;   // changes the run made after the copy, oldest first
  std::size_t next_later_ = 0;
  long target_ = 0;                 // the run's tick when last seen
  std::vector<Item> batch_;
  long last_frame_tick_ = -1;
};

}  // namespace

void start_history(HistoryPlan plan, Downloads& downloads) {
  std::make_shared<HistoryJob>(std::move(plan), downloads)->post();
}

}  // namespace biped::server
