//! A bag file's bytes through graft-bag's reader: the MCAP container (every record's length
//! bounded), then each message as replay would decode it by its channel's type.
#![no_main]

use graft_bag::mcap_read::for_each_message;
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let _ = for_each_message::<()>(data, |channel, payload| {
        graft_fuzz_messages::decode_as(&channel.type_name, payload);
        Ok(())
    });
});

#[path = "common.rs"]
mod graft_fuzz_messages;
